"""Messages of chunked MCAP files, a chunk at a time: the bulk path under `pipeline.ingest.readers`.

`mcap`'s reader builds a Python record object per message (and a heap entry per message in log
time order), which costs more than the rest of the IMU ingest together. Here `mcap` still reads
the summary (channels, statistics, chunk indexes) and each Chunk record; the chunk is
decompressed with the codecs `mcap` itself uses, its CRC is checked, and the message records
inside are split with one `struct` call each, keeping only (log time, payload) of the wanted
channels. Anything that is not a chunked file (no chunk index) goes through `mcap`'s own
reader unchanged.

Errors are `McapChunkError` naming the chunk's byte offset; the caller adds the file.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterable
from typing import IO

from mcap.data_stream import ReadDataStream
from mcap.reader import Summary
from mcap.records import Chunk

from pipeline.ingest.errors import McapChunkError

MESSAGE_OPCODE = 0x05
CHUNK_OPCODE = 0x06
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, content length
_MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def decompress_chunk(chunk: Chunk, offset: int, validate_crc: bool = True) -> bytes:
    """The chunk's records as bytes, CRC-checked when the writer stored a CRC (non-zero).

    Not `mcap.stream_reader.get_chunk_data_stream`: it passes a chunk of unknown compression
    through as if uncompressed and never checks the decompressed size, both silent here.
    """
    if chunk.compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(chunk.data,
                                                       max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise McapChunkError(f"chunk at byte {offset}: unknown compression "
                             f"{chunk.compression!r}")
    if len(data) != chunk.uncompressed_size:
        raise McapChunkError(f"chunk at byte {offset}: {len(data)} bytes after decompression, "
                             f"the chunk says {chunk.uncompressed_size}")
    if validate_crc and chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise McapChunkError(f"chunk at byte {offset}: CRC mismatch (stored "
                             f"{chunk.uncompressed_crc:#010x}, computed {zlib.crc32(data):#010x})")
    return data


def split_messages(
    data: bytes, wanted: set[int], raws: dict[int, list[bytes]], logs: dict[int, list[int]],
    offset: int = 0,
) -> int:
    """Append (payload, log time) of every Message record of a `wanted` channel in `data`.

    Returns the number of Message records seen (all channels). Raises `McapChunkError` when a
    record runs past the end of the chunk.
    """
    record_header, message_header = _RECORD_HEADER.unpack_from, _MESSAGE_HEADER.unpack_from
    head, msg_head = _RECORD_HEADER.size, _MESSAGE_HEADER.size
    pos, end, seen = 0, len(data), 0
    while pos < end:
        if pos + head > end:
            raise McapChunkError(f"chunk at byte {offset}: truncated record header at {pos}")
        opcode, length = record_header(data, pos)
        pos += head
        stop = pos + length
        if stop > end:
            raise McapChunkError(f"chunk at byte {offset}: record at {pos - head} claims "
                                 f"{length} bytes, {end - pos} left")
        if opcode == MESSAGE_OPCODE:
            if length < msg_head:
                raise McapChunkError(f"chunk at byte {offset}: message record of {length} bytes")
            seen += 1
            channel, _, log_time, _ = message_header(data, pos)
            if channel in wanted:
                raws[channel].append(data[pos + msg_head:stop])
                logs[channel].append(log_time)
        pos = stop
    return seen


def read_channels(
    stream: IO[bytes], summary: Summary, channel_ids: Iterable[int], validate_crcs: bool = True
) -> tuple[dict[int, list[bytes]], dict[int, list[int]]] | None:
    """Payloads and log times [ns] of `channel_ids`, chunk by chunk in file order.

    Returns None when the file has no chunk index (the caller reads it with `mcap`'s reader).
    """
    if not summary.chunk_indexes:
        return None
    wanted = set(channel_ids)
    raws: dict[int, list[bytes]] = {c: [] for c in wanted}
    logs: dict[int, list[int]] = {c: [] for c in wanted}
    for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        stream.seek(index.chunk_start_offset, io.SEEK_SET)
        head = stream.read(_RECORD_HEADER.size)
        if len(head) < _RECORD_HEADER.size:
            raise McapChunkError(f"chunk at byte {index.chunk_start_offset}: past end of file")
        opcode, length = _RECORD_HEADER.unpack(head)
        if opcode != CHUNK_OPCODE:
            raise McapChunkError(f"chunk index points at byte {index.chunk_start_offset}, "
                                 f"which holds opcode {opcode:#04x}, not a chunk")
        body = stream.read(length)
        if len(body) < length:
            raise McapChunkError(f"chunk at byte {index.chunk_start_offset}: {len(body)} of "
                                 f"{length} bytes (file truncated)")
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        data = decompress_chunk(chunk, index.chunk_start_offset, validate_crcs)
        split_messages(data, wanted, raws, logs, index.chunk_start_offset)
    return raws, logs
