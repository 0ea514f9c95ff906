"""The verification suite: every capability's cases, run together by ``flapshell verify``."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

from flapshell.io import results_folder
from flapshell.runtime import setup
from flapshell.verification import aero, coupling, sensitivity, structure
from flapshell.verification.records import Record, records_table

log = logging.getLogger(__name__)

#: The modules that provide ``cases(quick: bool) -> list[Record]``, by capability.
CAPABILITIES = {"aero": aero, "structure": structure, "coupling": coupling, "sensitivity": sensitivity}


def run_suite(quick: bool = True, out: Path | None = None, progress=None) -> list[Record]:
    """Run every capability's verification cases; write ``verification.json`` to ``out``.

    ``progress``, if given, is called with one line of text per capability (the CLI prints it).
    """
    setup()
    records: list[Record] = []
    timings: dict[str, float] = {}
    for name, mod in CAPABILITIES.items():
        t0 = time.perf_counter()
        recs = mod.cases(quick=quick)
        timings[name] = time.perf_counter() - t0
        log.info("%s: %d cases in %.1f s", name, len(recs), timings[name])
        if progress is not None:
            progress(f"[{name}] {len(recs)} cases in {timings[name]:.1f} s")
        records.extend(recs)
    table = records_table(records)
    if out is not None:
        with results_folder(out) as tmp:
            (tmp / "verification.json").write_text(json.dumps([r.to_dict() for r in records], indent=2) + "\n")
            (tmp / "verification.txt").write_text(table + "\n")
            (tmp / "timings.json").write_text(json.dumps({"quick": quick, "seconds": timings}, indent=2) + "\n")
    return records
