"""The table of NESM log formats (`pipeline.core.recording_formats`) and what reads it.

The table keeps the names, order, suffixes and messages the formats had before it existed; a
format added to it is accepted by ``sim.formats``, detected by ingest and expected in a
simulated folder without any other edit.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
import yaml
from pydantic import ValidationError
from rosbags.rosbag2 import StoragePlugin

from pipeline.core import recording_formats as rf
from pipeline.ingest.errors import RecordingError
from pipeline.ingest.readers import detect_format
from pipeline.ingest.simfolder import foreign_files
from pipeline.simulate.params import SimParams
from pipeline.simulate.writers import NESM_FORMATS
from tests.helpers.repo import ROOT


def _sim(formats: list[str]) -> SimParams:
    raw = yaml.safe_load((ROOT / "params.yaml").read_text())["sim"]
    return SimParams.model_validate({**raw, "formats": formats})


FAKE = rf.RecordingFormat("ros2_fake", "ROS 2 bag, a storage for the test", 2, ".fake",
                          storage="MCAP")


def test_the_table_is_the_names_order_and_suffixes_the_formats_had() -> None:
    assert rf.names() == rf.written_names() == NESM_FORMATS == ("ros1", "ros2_sqlite3",
                                                                 "ros2_mcap")
    assert [(f.ros, f.suffix, f.folder, f.sqlite) for f in rf.FORMATS.values()] == [
        (1, ".bag", False, False), (2, ".db3", True, True), (2, ".mcap", True, False)]
    assert rf.suffix_list() == ".bag, .db3 or .mcap"
    assert rf.get("ros1").log_name("drink-p00-r1") == "drink-p00-r1.bag"
    assert rf.get("ros2_mcap").log_name("drink-p00-r1") == "drink-p00-r1"
    assert rf.get("ros2_sqlite3").folder_files("t") == ("metadata.yaml", "t.db3")
    assert rf.IMU_SUFFIX == ".mcap"


def test_every_ros2_storage_is_one_rosbags_writes() -> None:
    for f in rf.FORMATS.values():
        assert (f.storage in StoragePlugin.__members__) if f.folder else f.storage is None, f


def test_an_unknown_format_raises_naming_the_known_ones() -> None:
    with pytest.raises(ValueError, match=r"'ros3' \(known: ros1, ros2_sqlite3, ros2_mcap\)"):
        rf.get("ros3")
    with pytest.raises(ValidationError, match="unknown NESM log format 'ros3'"):
        _sim(["ros3"])
    assert _sim(["ros2_mcap", "ros1"]).formats == ("ros2_mcap", "ros1")


def test_detection_keeps_its_precedence_and_messages(tmp_path: Path) -> None:
    both = tmp_path / "both"
    both.mkdir()
    (both / "both.db3").touch()
    (both / "both.mcap").touch()
    assert detect_format(both) == "ros2_mcap"  # a folder with both storages: MCAP, as before
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "metadata.yaml").touch()
    with pytest.raises(RecordingError, match=r"holds no \.db3 or \.mcap storage"):
        detect_format(empty)
    odd = tmp_path / "log.txt"
    odd.touch()
    with pytest.raises(RecordingError, match=r"suffix '\.txt'; \.bag, \.db3 or \.mcap\)"):
        detect_format(odd)


def test_a_format_added_to_the_table_is_read_everywhere(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setitem(rf.FORMATS, FAKE.name, FAKE)
    # sim.formats accepts it,
    assert _sim([FAKE.name, "ros1"]).formats == (FAKE.name, "ros1")
    # ingest detects it (a bag folder with its storage, or a lone storage file),
    folder = tmp_path / "t"
    folder.mkdir()
    for name in FAKE.folder_files("t"):
        (folder / name).touch()
    assert detect_format(folder) == FAKE.name
    assert detect_format(folder / "t.fake") == FAKE.name
    # and a simulated folder expects its files.
    sim = tmp_path / "sim"
    (sim / "nesm/t").mkdir(parents=True)
    (sim / "nesm/t/t.fake").touch()
    (sim / "nesm/t/metadata.yaml").touch()
    (sim / "truth").mkdir()
    pd.DataFrame({"trial_id": ["t"]}).to_parquet(sim / "truth/clock.parquet")
    (sim / "trials.csv").write_text("trial_id,nesm_path,imu_path\nt,nesm/t,imu/t.mcap\n")
    assert [f.path for f in foreign_files(sim)] == []
