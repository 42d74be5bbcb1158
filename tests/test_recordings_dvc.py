"""What docs/recordings.md says DVC does to a tracked recordings folder, on a toy repository.

`dvc repro` never reverts or deletes recordings that changed after ``dvc add``: it records their
new state in the ``.dvc`` file ("Verifying data sources") and leaves every file as it is; and
`dvc checkout` refuses to remove files that were never added. (The pipeline's own guarantee —
no stage writes there — is tested by tests/test_recordings_dropin.py and tests/core.)
"""

from __future__ import annotations

from pathlib import Path

from tests.helpers.recordings import sha256_tree
from tests.helpers.repo import run


def _toy(root: Path) -> Path:
    run(["git", "init", "-q"], root)
    run(["dvc", "init", "-q"], root)
    rec = root / "data" / "recordings"
    rec.mkdir(parents=True)
    (rec / "a.bag").write_bytes(b"session a")
    (root / "dvc.yaml").write_text(
        "stages:\n  count:\n    cmd: ls data/recordings | wc -l > n.txt\n"
        "    deps: [data/recordings]\n    outs: [n.txt]\n")
    run(["dvc", "add", "-q", "data/recordings"], root)
    run(["git", "add", "-A"], root)
    run(["git", "commit", "-qm", "toy"], root)
    run(["dvc", "repro", "-q"], root)
    return rec


def test_dvc_repro_keeps_changed_recordings_and_checkout_refuses_to_drop_them(
        tmp_path: Path) -> None:
    rec = _toy(tmp_path)
    (rec / "b.bag").write_bytes(b"session b, not yet added")
    (rec / "a.bag").write_bytes(b"session a, edited")
    before = sha256_tree(rec)
    run(["dvc", "repro"], tmp_path)
    assert sha256_tree(rec) == before
    assert (tmp_path / "n.txt").read_text().strip() == "2"
    (rec / "c.bag").write_bytes(b"session c")
    proc = run(["dvc", "checkout"], tmp_path, check=False)
    assert proc.returncode != 0 and "without confirmation" in proc.stderr
    assert (rec / "c.bag").read_bytes() == b"session c"
