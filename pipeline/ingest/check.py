"""``python -m pipeline check-recordings [--params params.yaml] [--recordings DIR]``.

What a lab runs before ``dvc repro`` (docs/recordings.md): the manifest and scene check that
ingest runs first (`pipeline.ingest.manifest`), on `paths.recordings` of the params file (or
another folder given with ``--recordings``). Prints a summary and exits 0 when the folder meets
the contract; otherwise raises `ManifestError` (one line per violation, each naming file, row and
column; ``python -m pipeline`` turns it into exit code 2). Reads only; writes nothing.

It also refuses (exit 2) while ``paths.sim`` holds files `simulate` did not write
(`pipeline.ingest.simfolder`): a lab session dropped into ``data/sim/`` would pass the manifest
check and be deleted by the next ``dvc repro``. ``--sim-only`` runs that check alone (``make
repro`` runs it before ``dvc repro``; an absent ``data/sim/`` passes).
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from pipeline.core.params import load_params, stage_sections
from pipeline.core.readonly import read_only
from pipeline.ingest.errors import ManifestError
from pipeline.ingest.manifest import check_recordings
from pipeline.ingest.params import SECTIONS
from pipeline.ingest.simfolder import refuse_foreign

PARAMS = ("seed", "ingest", "paths")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipeline check-recordings",
                                     description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--recordings", default=None,
                        help="folder to check (default: paths.recordings of the params file)")
    parser.add_argument("--sim-only", action="store_true",
                        help="only check that paths.sim holds nothing simulate did not write")
    args = parser.parse_args(argv)
    params = load_params(args.params, stage_sections(PARAMS, SECTIONS))
    sim = params.paths["sim"]
    suggested = ("data/recordings" if params.paths.simulated
                 else str(params.paths.recordings))
    with read_only(sim):
        refuse_foreign(params.paths.sim, suggested)
    if args.sim_only:
        print(f"{params.paths.sim}: holds only what simulate wrote"
              if sim.is_dir() else f"{params.paths.sim}: not simulated yet")
        return 0
    root = Path(args.recordings) if args.recordings else params.paths["recordings"]
    with read_only(root):
        check = check_recordings(root, params.ingest)
    if not check.ok:
        raise ManifestError(check.path, check.violations)
    tasks = dict(Counter(check.rows["task"]))
    print(f"{root}: {len(check.rows)} trials meet the manifest contract "
          f"({', '.join(f'{t} {n}' for t, n in sorted(tasks.items()))}; "
          f"{check.rows['subject_id'].nunique()} subject(s))")
    for u in check.unmatched + check.orphans:
        print(f"  warning: {u.file}: {u.reason} (ingest quarantines {u.trial_id!r})")
    if not params.paths.simulated and args.recordings is None:
        print("  source: paths.recordings = "
              f"{params.paths.recordings} (real recordings; simulate writes {params.paths.sim})")
    return 0
