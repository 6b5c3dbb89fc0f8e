"""Compare every number of two reproduction reports (``report.md``), wall times and paths aside.

    .venv/bin/python studies/compare_reports.py OLD.md NEW.md
    .venv/bin/python studies/compare_reports.py docs/figures/full-report.md reports/full/report.md

Both reports are read line by line. On each line, every number (the regex :data:`NUMBER`:
integers, decimals, exponents, with their sign) is compared as the text it is printed as;
what is not a number must be the same text too. Left out of the comparison:

- wall times: ``wall time N s`` in the header, the ``## Timings`` table, and the three
  timing columns (exact [s], FD [s], FD/exact cost) of the sensitivities table;
- paths: any `` `…` `` span holding a ``/`` (the command line's ``--out``, the designs'
  profile paths).

Prints one line per difference (``line N [section]: old -> new``) and exits 1 if there is
any, else prints ``identical: N numbers on M lines compared`` and exits 0. Not a timing.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

#: A number as the report prints it: sign, digits, decimals, exponent (``-1.2e-05``, ``405``).
NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
_PATH = re.compile(r"`[^`]*/[^`]*`")
_WALL = re.compile(r"wall time [-+]?\d+(?:\.\d+)? s")
_MASK = "<skipped>"
# Cells of the sensitivities table that are wall times: exact [s], FD [s], FD/exact cost.
_SENSITIVITY_TIMINGS = (1, 3, 4)


def _masked(line: str, section: str) -> str:
    """``line`` with its paths and wall times replaced by a marker."""
    line = _WALL.sub(f"wall time {_MASK} s", _PATH.sub(f"`{_MASK}`", line))
    if section == "## Timings" and line.startswith("|") and not line.startswith("| part"):
        return re.sub(r"\|[^|]*\|\s*$", f"| {_MASK} |", line)
    if section.startswith("### Exact vs finite-difference") and line.startswith("| "):
        cells = line.split("|")[1:-1]
        if cells and cells[0].strip() not in ("model",):
            for i in _SENSITIVITY_TIMINGS:
                if i < len(cells):
                    cells[i] = f" {_MASK} "
            return "|" + "|".join(cells) + "|"
    return line


def _lines(text: str) -> list[tuple[str, str]]:
    """(section heading, masked line) per line of a report."""
    out, section = [], ""
    for line in text.splitlines():
        if line.startswith("#"):
            section = line.strip()
        out.append((section, _masked(line, section)))
    return out


def compare_reports(old: str, new: str) -> tuple[list[str], int]:
    """The differences between two report texts, and how many numbers were compared.

    Parameters
    ----------
    old, new : str
        The two ``report.md`` texts.

    Returns
    -------
    tuple of (list of str, int)
        One line per difference (empty when every number and every text is the same), and
        the numbers compared on the lines both reports have.
    """
    a, b = _lines(old), _lines(new)
    diffs, compared = [], 0
    if len(a) != len(b):
        diffs.append(f"{len(a)} lines vs {len(b)} lines")
    for i, ((sec, la), (_, lb)) in enumerate(zip(a, b), start=1):
        na, nb = NUMBER.findall(la), NUMBER.findall(lb)
        compared += min(len(na), len(nb))
        if NUMBER.sub("#", la) != NUMBER.sub("#", lb):
            diffs.append(f"line {i} [{sec}]: text differs:\n  - {la}\n  + {lb}")
        elif na != nb:
            changed = [f"{x} -> {y}" for x, y in zip(na, nb) if x != y]
            diffs.append(f"line {i} [{sec}]: " + ", ".join(changed))
    return diffs, compared


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("old", type=Path, help="the reference report.md")
    ap.add_argument("new", type=Path, help="the report.md to check")
    a = ap.parse_args(argv)
    old, new = (p.read_text(encoding="utf-8") for p in (a.old, a.new))
    diffs, compared = compare_reports(old, new)
    for d in diffs:
        print(d)
    if diffs:
        print(f"{len(diffs)} difference(s); {compared} numbers compared")
        return 1
    print(f"identical: {compared} numbers on {len(old.splitlines())} lines compared")
    return 0


if __name__ == "__main__":
    sys.exit(main())
