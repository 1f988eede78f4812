"""JUnit XML for a CI server: one test suite, one test case per scenario, a failure per failed criterion."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

from core.errors import NxtwayError, refuse_output_over_input


def check_junit_path(path: str | os.PathLike, scenario_files: Iterable[str | os.PathLike] = (),
                     log_paths: Iterable[str | os.PathLike] = ()) -> None:
    """NxtwayError now, before any run, if the report could not be written at `path` (a directory, under a file, no
    permission) or would overwrite a scenario file or a run's log; missing folders are created when it is written, as for logs."""
    path = Path(path)
    refuse_output_over_input(path, {p: "a scenario file" for p in scenario_files}, "--junit")
    if any(os.path.abspath(path) == os.path.abspath(p) for p in log_paths):
        raise NxtwayError(f"--junit {path}: that is also a run's log; choose another file")
    if path.is_dir():
        raise NxtwayError(f"--junit {path}: it is a directory; give a file name such as {path / 'report.xml'}")
    ancestor = path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise NxtwayError(f"--junit {path}: {ancestor} is not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise NxtwayError(f"--junit {path}: permission denied")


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
    target = Path(path)
    partial = target.with_name(target.name + ".partial")
    try:  # written aside and renamed into place: a full disk leaves no half (or empty) report under the report's name
        target.parent.mkdir(parents=True, exist_ok=True)
        ET.ElementTree(suite).write(partial, encoding="utf-8", xml_declaration=True)
        os.replace(partial, target)
    except OSError as exc:
        partial.unlink(missing_ok=True)
        raise NxtwayError(f"--junit {path}: cannot write the report: {exc.strerror or exc}") from exc
