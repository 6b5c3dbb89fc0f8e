"""``studies/compare_reports.py``: every number of two reports compared, wall times and
paths aside (the check that a change leaves the full reproduction's numbers as they were)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_SCRIPT = ROOT / "studies" / "compare_reports.py"
_spec = importlib.util.spec_from_file_location("compare_reports", _SCRIPT)
compare = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(compare)

REPORT = (ROOT / "docs/figures/full-report.md").read_text(encoding="utf-8")


def test_a_report_equals_itself_and_wall_times_and_paths_do_not_count():
    diffs, n = compare.compare_reports(REPORT, REPORT)
    assert diffs == [] and n > 800
    other = (
        REPORT.replace("wall time 501 s", "wall time 733 s")
        .replace("--out reports/full", "--out /tmp/repro-full")
        .replace("`/work/main/auv_excite/", "`/elsewhere/auv_excite/")
    )
    lines = other.splitlines()
    timings = lines.index("## Timings")
    lines[timings + 4] = "| sway | 999.9 |"  # a wall time
    sens = next(i for i, s in enumerate(lines) if s.startswith("| sway | ") and "rk4" in s)
    cells = lines[sens].split("|")
    cells[2], cells[4], cells[5] = " 9.999 ", " 9.999 ", " 99.9 "  # exact [s], FD [s], cost
    lines[sens] = "|".join(cells)
    assert compare.compare_reports(REPORT, "\n".join(lines) + "\n")[0] == []


def test_a_changed_number_or_text_is_reported():
    changed = REPORT.replace("robust 1000/1000 (100.0 %), optimal 542/1000", "robust "
                             "1000/1000 (100.0 %), optimal 543/1000")  # fmt: skip
    diffs, _ = compare.compare_reports(REPORT, changed)
    assert len(diffs) == 1 and "542 -> 543" in diffs[0] and "[## Claims]" in diffs[0]
    diffs, _ = compare.compare_reports(REPORT, REPORT.replace("Reproduced: robust", "Yes: robust"))
    assert len(diffs) == 1 and "text differs" in diffs[0]
    assert compare.compare_reports(REPORT, REPORT + "one more line\n")[0] == [
        f"{len(REPORT.splitlines())} lines vs {len(REPORT.splitlines()) + 1} lines"
    ]
