"""Tables written and read piece by piece, so a stage's memory does not grow with the dataset.

`ParquetStream` appends per-trial frames to one Parquet file in row groups of about
`row_group_rows` rows (the file reads back exactly as the concatenation of the frames, in order);
`iter_groups` reads such a file back one key (e.g. one trial) at a time, in file order.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import TracebackType

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

ROW_GROUP_ROWS = 1 << 17  # ~131k rows per row group: a few MB per column chunk


class ParquetStream:
    """Append DataFrames to one Parquet file; `schema`, or else the first frame, fixes its types
    (pass `schema` when a first frame could leave a type open, e.g. only empty lists).

    Use as a context manager; `path` is complete only after the block exits without error.
    Frames are buffered until `row_group_rows` rows are waiting, then written as one row group.
    A stream that received no frame writes `empty` (when given) so the file always exists.
    """

    def __init__(
        self,
        path: Path | str,
        compression: str = "zstd",
        row_group_rows: int = ROW_GROUP_ROWS,
        empty: pd.DataFrame | None = None,
        schema: pa.Schema | None = None,
    ) -> None:
        self.path = Path(path)
        self.compression = compression
        self.row_group_rows = int(row_group_rows)
        self.empty = empty
        self.n_rows = 0
        self._given = schema
        self._schema: pa.Schema | None = None
        self._writer: pq.ParquetWriter | None = None
        self._buffer: list[pa.Table] = []
        self._buffered = 0

    def __enter__(self) -> ParquetStream:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        return self

    def write(self, frame: pd.DataFrame) -> None:
        """Append `frame` (its index is not stored, as ``to_parquet(index=False)``)."""
        if self._schema is None:
            table = pa.Table.from_pandas(frame, schema=self._given, preserve_index=False)
            self._schema = table.schema
            self._writer = pq.ParquetWriter(self.path, self._schema, compression=self.compression)
        else:
            table = pa.Table.from_pandas(frame, schema=self._schema, preserve_index=False)
        self._buffer.append(table)
        self._buffered += table.num_rows
        self.n_rows += table.num_rows
        if self._buffered >= self.row_group_rows:
            self._flush()

    def _flush(self) -> None:
        if self._buffer and self._writer is not None:
            self._writer.write_table(pa.concat_tables(self._buffer),
                                     row_group_size=max(self._buffered, 1))
        self._buffer, self._buffered = [], 0

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self._flush()
        if self._writer is not None:
            self._writer.close()
        elif exc_type is None and self.empty is not None:
            self.empty.to_parquet(self.path, index=False, compression=self.compression)
        if exc_type is not None:
            self.path.unlink(missing_ok=True)


def iter_groups(
    path: Path | str, key: str, columns: Sequence[str] | None = None, batch_rows: int = 65536
) -> Iterator[tuple[str, pd.DataFrame]]:
    """``(key value, its rows)`` of a Parquet file whose rows are grouped by `key`, in file order.

    Reads `batch_rows` at a time: memory holds one batch and one group, not the file. A key
    that appears in two separate runs of rows is yielded twice (the caller decides).
    """
    file = pq.ParquetFile(path)
    cols = None if columns is None else list(dict.fromkeys([key, *columns]))
    pending: pd.DataFrame | None = None
    for batch in file.iter_batches(batch_size=batch_rows, columns=cols):
        frame = batch.to_pandas()
        if pending is not None:
            frame = pd.concat([pending, frame], ignore_index=True)
        keys = frame[key].to_numpy(dtype=object)
        # Every run of equal keys but the last is complete; the last may continue.
        starts = [0, *(np.flatnonzero(keys[1:] != keys[:-1]) + 1).tolist()]
        for a, b in itertools.pairwise(starts):
            yield str(keys[a]), frame.iloc[a:b].reset_index(drop=True)
        pending = frame.iloc[starts[-1]:].reset_index(drop=True) if len(frame) else None
    if pending is not None and len(pending):
        yield str(pending[key].iloc[0]), pending
