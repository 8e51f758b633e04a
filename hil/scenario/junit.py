"""A scenario's results as files: JUnit XML (one ``testsuite`` per scenario, one ``testcase``
per step) and a Markdown summary."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Sequence

from hil.scenario.expect import ScenarioResult

__all__ = ["write_junit", "write_summary"]


def write_junit(results: Sequence[ScenarioResult], path: Path) -> Path:
    """One ``testsuite`` per scenario, one ``testcase`` per step (failures with the messages)."""
    root = ET.Element("testsuites")
    for res in results:
        suite = ET.SubElement(root, "testsuite", name=res.name, tests=str(len(res.steps) + len(res.run_checks)),
                              failures=str(sum(1 for s in res.steps if not s.ok and not s.skipped)
                                           + sum(1 for c in res.run_checks if not c.ok)),
                              skipped=str(sum(1 for s in res.steps if s.skipped)), time=f"{res.wall_s:.3f}")
        for s in res.steps:
            case = ET.SubElement(suite, "testcase", classname=res.name, name=f"{s.index:02d} {s.label}",
                                 time=f"{s.seconds:.3f}")
            if s.skipped:
                ET.SubElement(case, "skipped", message=s.error or "skipped")
            elif not s.ok:
                text = s.failure_text()
                ET.SubElement(case, "failure", message=text.splitlines()[0] if text else "failed").text = text
        for c in res.run_checks:
            case = ET.SubElement(suite, "testcase", classname=res.name, name=f"loop {c.name}")
            if not c.ok:
                ET.SubElement(case, "failure", message=c.message).text = c.message
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path


def write_summary(res: ScenarioResult, path: Path) -> Path:
    lines = [f"# Scenario {res.name}: {'PASSED' if res.ok else 'FAILED'}", "",
             f"File: `{res.path}`; wall time {res.wall_s:.1f} s; loop: {res.loop.get('ticks')} ticks, "
             f"{res.loop.get('overruns')} overruns, {res.loop.get('skipped')} skipped.", "",
             "| # | step | result | ticks | details |", "|---|---|---|---|---|"]
    for s in res.steps:
        verdict = "skipped" if s.skipped else ("PASS" if s.ok else "FAIL")
        detail = "; ".join(c.message for c in s.checks if not c.ok) or (s.error or "")
        if s.metrics and s.ok:
            detail = ", ".join(f"{k} {v:.4g}" for k, v in s.metrics.items() if k in ("peak_to_peak", "band_10_30_max", "reduction_pct"))
        lines.append(f"| {s.index} | {s.label} | {verdict} | {s.first_tick}..{s.last_tick} | {detail} |")
    for c in res.run_checks:
        lines.append(f"| - | loop {c.name} | {'PASS' if c.ok else 'FAIL'} | | {'' if c.ok else c.message} |")
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


