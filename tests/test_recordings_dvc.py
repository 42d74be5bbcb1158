"""What docs/recordings.md says DVC does to a tracked recordings folder, on a toy repository.

`dvc repro` never reverts or deletes recordings that changed after ``dvc add``: it records their
new state in the ``.dvc`` file ("Verifying data sources") and leaves every file as it is; and
`dvc checkout` refuses to remove files that were never added. (The pipeline's own guarantee —
no stage writes there — is tested by tests/test_recordings_dropin.py and tests/core.)

Then the hazards the document warns about, each with the command it gives: its status command
names a changed file; `dvc gc -w -f` loses an older version that `dvc gc --all-commits -f` keeps
and that a pushed remote restores; `git clean -fdx` deletes the recordings and the cache, and
`git clean -fd` does not.
"""

from __future__ import annotations

import re
from pathlib import Path

from tests.helpers.recordings import sha256_tree
from tests.helpers.repo import ROOT, run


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


# ------------------------------------------------- the hazards docs/recordings.md warns about

DOC = ROOT / "docs" / "recordings.md"


def _doc_sh_lines() -> list[str]:
    """Every command line of the document's ``sh`` blocks."""
    blocks = re.findall(r"^ *```sh\n(.*?)^ *```", DOC.read_text(), flags=re.M | re.S)
    return [line.strip() for block in blocks for line in block.splitlines() if line.strip()]


def _hazards() -> dict[str, str]:
    """The hazard table: dangerous command -> the safe one beside it."""
    rows = re.findall(r"^\| `([^`]+)` \|[^|]+\| `([^`]+)` \|$", DOC.read_text(), flags=re.M)
    return dict(rows)


def _two_versions(root: Path) -> tuple[Path, dict[str, str]]:
    """A toy repository whose recordings have two committed versions; the first's hashes."""
    root.mkdir()
    rec = _toy(root)
    first = sha256_tree(rec)
    (rec / "b.bag").write_bytes(b"session b")
    run(["dvc", "add", "-q", "data/recordings"], root)
    run(["git", "commit", "-qam", "session b"], root)
    return rec, first


def _checkout_first_version(root: Path) -> None:
    run(["git", "checkout", "-q", "HEAD~1", "--", "data/recordings.dvc"], root)
    run(["dvc", "checkout"], root, check=False)


def test_the_documented_status_command_names_the_changed_file(tmp_path: Path) -> None:
    status = [line for line in _doc_sh_lines() if line.startswith("dvc data status")]
    assert status == ["dvc data status --granular"]
    rec = _toy(tmp_path)
    (rec / "a.bag").write_bytes(b"session a, edited")
    (rec / "c.bag").write_bytes(b"session c, not yet added")
    out = run(status[0].split(), tmp_path).stdout
    assert "modified: data/recordings/a.bag" in out and "added: data/recordings/c.bag" in out
    # Why not `dvc status`: it names the folder only.
    assert "a.bag" not in run(["dvc", "status", "data/recordings.dvc"], tmp_path).stdout


def test_the_hazard_table_warns_about_gc_and_clean_with_a_safe_command() -> None:
    assert _hazards() == {"dvc gc -w -f": "dvc gc --all-commits -f",
                          "git clean -fdx": "git clean -fd"}


def test_dvc_gc_workspace_loses_the_older_version_and_the_safe_gc_keeps_it(
        tmp_path: Path) -> None:
    (danger, safe), = [(d, s) for d, s in _hazards().items() if d.startswith("dvc gc")]
    rec, first = _two_versions(tmp_path / "danger")
    run(danger.split(), tmp_path / "danger")
    _checkout_first_version(tmp_path / "danger")
    assert not rec.exists() or sha256_tree(rec) != first  # the hazard the table warns of
    rec, first = _two_versions(tmp_path / "safe")
    run(safe.split(), tmp_path / "safe")
    _checkout_first_version(tmp_path / "safe")
    assert sha256_tree(rec) == first


def test_a_pushed_remote_restores_what_gc_removed(tmp_path: Path) -> None:
    """Step 3's remote: even after `dvc gc -w -f`, `dvc pull` brings the older version back."""
    remote = [line for line in _doc_sh_lines() if line.startswith("dvc remote add")]
    assert remote == ['dvc remote add --default --force lab "$DVC_REMOTE"']
    rec = _toy(tmp_path)
    first = sha256_tree(rec)
    run(["dvc", "remote", "add", "--default", "--force", "lab", str(tmp_path / "remote")],
        tmp_path)
    run(["git", "commit", "-qam", "remote"], tmp_path)
    run(["dvc", "push", "-q"], tmp_path)
    (rec / "b.bag").write_bytes(b"session b")
    run(["dvc", "add", "-q", "data/recordings"], tmp_path)
    run(["git", "commit", "-qam", "session b"], tmp_path)
    run(["dvc", "push", "-q"], tmp_path)
    run(["dvc", "gc", "-w", "-f"], tmp_path)
    run(["git", "checkout", "-q", "HEAD~2", "--", "data/recordings.dvc"], tmp_path)
    run(["dvc", "pull", "-q"], tmp_path)
    assert sha256_tree(rec) == first


def test_git_clean_x_deletes_recordings_and_cache_and_the_safe_clean_keeps_them(
        tmp_path: Path) -> None:
    (danger, safe), = [(d, s) for d, s in _hazards().items() if d.startswith("git clean")]
    for name, command in (("safe", safe), ("danger", danger)):
        root = tmp_path / name
        root.mkdir()
        rec = _toy(root)
        kept = sha256_tree(rec)
        (root / "scratch.txt").write_text("untracked")
        run(command.split(), root)
        assert not (root / "scratch.txt").exists()
        if name == "safe":
            assert sha256_tree(rec) == kept and (root / ".dvc/cache").is_dir()
        else:
            assert not rec.exists() and not (root / ".dvc/cache").exists()
