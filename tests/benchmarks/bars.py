"""Bars and output for the benchmarks: every number the README quotes, printed beside the
bar it must meet, and the JSON files under out/bench/.

A bench script reports each quoted figure through `report_row` (or `at_most` / `at_least`,
which decide `ok` from the bar), so `make bench` shows a regression as MISS the moment it
happens, and the rows go into the script's JSON as {value, bar, unit, ok}. Bars are never
test assertions: timings on a shared machine are noisy, and a benchmark reports, it does
not fail.

Several scripts add to one file (capture.json gets the live capture numbers, the
independent-truth ones, the fidelity and the rig ones): `write_results` merges a script's
keys into the file instead of replacing what the others wrote.
"""

import json
import pathlib

OUT = pathlib.Path(__file__).resolve().parents[2] / "out" / "bench"


def _number(value):
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def report_row(name, value, bar, unit, ok, width=64):
    """Print one row -- met/MISS, the name, the measured value and the bar -- and return it
    as a JSON-ready dict. bar: the bar as text ("<= 0.5"); unit: of value and bar."""
    unit_text = f" {unit}" if unit else ""
    print(f"  {'met ' if ok else 'MISS'}  {name:<{width}} {_number(value):>10}{unit_text:<6}  bar {bar}{unit_text}")
    return {"value": value, "bar": bar, "unit": unit, "ok": bool(ok)}


def at_most(name, value, limit, unit=""):
    """A row whose bar is an upper limit."""
    return report_row(name, value, f"<= {_number(limit)}", unit, value <= limit)


def at_least(name, value, limit, unit=""):
    """A row whose bar is a lower limit."""
    return report_row(name, value, f">= {_number(limit)}", unit, value >= limit)


def write_results(filename, results):
    """Merge `results` (a dict) into out/bench/`filename` (read, update the keys, write); the path."""
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / filename
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        data = {}
    if not isinstance(data, dict):
        data = {}
    data.update(results)
    path.write_text(json.dumps(data, indent=2, default=float) + "\n")
    print(f"wrote {path}")
    return path
