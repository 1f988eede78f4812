"""JUnit XML for a CI server: one test suite, one test case per scenario, a failure per failed criterion."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Iterable


def write_junit(path: str | Path, results: Iterable) -> None:
    """Write the results of `nxtway sil` (RunResult objects) as a JUnit report."""
    results = list(results)
    suite = ET.Element(
        "testsuite",
        name="nxtway.sil",
        tests=str(len(results)),
        failures=str(sum(not r.passed for r in results)),
        errors="0",
        time=f"{sum(r.wall_time_s for r in results):.3f}",
    )
    for r in results:
        case = ET.SubElement(suite, "testcase", classname="nxtway.sil", name=r.scenario, time=f"{r.wall_time_s:.3f}")
        failed = [c for c in r.criteria if not c["passed"]]
        if failed:
            text = "\n".join(f"{c['name']}: value {c['value']}, limit {c['limit']}" for c in failed)
            ET.SubElement(case, "failure", message="; ".join(c["name"] for c in failed), type="CriterionFailed").text = text
        ET.SubElement(case, "system-out").text = f"log: {r.log}\n" + "\n".join(
            f"{c['name']}: {'pass' if c['passed'] else 'FAIL'} value={c['value']} limit={c['limit']}" for c in r.criteria
        )
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(suite).write(path, encoding="utf-8", xml_declaration=True)
