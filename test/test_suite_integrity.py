"""The suite cannot pass by skipping (issue 14): no skip guard in the test sources, no skip/skipif marker and no
lax xfail in the collected suite, and test/conftest.py's strict hook really turns every kind of skip into a
failure (checked on a throw-away test folder run in a subprocess).

The collected suite is read from this run's own session when it collected every test file (``make test``: free),
else from a ``pytest --collect-only`` subprocess over test/ (~15-30 s on 2 busy cores).
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from xml.etree import ElementTree

TEST_DIR = Path(__file__).resolve().parent
REPO = TEST_DIR.parent
THIS = Path(__file__).resolve()

# Calls and markers that turn a broken install into a skip (this file itself writes them into its fixture tests).
GUARDS = re.compile(r"importorskip\s*\(|pytest\.skip\s*\(|mark\.skip(if)?\b|pytest\.xfail\s*\(|strict\s*=\s*False")


def _test_files() -> set[Path]:
    return {p.resolve() for p in TEST_DIR.rglob("test_*.py")}


def _strict_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PIP_TEST_MARKS_OUT"}
    return {**env, "PIP_TEST_STRICT": "1", **extra}


def test_no_skip_guard_in_the_test_sources():
    hits = [f"{path.relative_to(REPO)}:{n}: {line.strip()}"
            for path in sorted(TEST_DIR.rglob("*.py")) if path.resolve() != THIS
            for n, line in enumerate(path.read_text().splitlines(), 1) if GUARDS.search(line)]
    assert not hits, "skip guards hide a broken install; fail instead:\n" + "\n".join(hits)


def test_collected_suite_has_no_skip_marker_and_only_strict_xfail(request, suite_marker_problems, tmp_path):
    items = request.session.items
    if _test_files() <= {Path(item.path).resolve() for item in items}:
        problems = {item.nodeid: suite_marker_problems(item) for item in items}
    else:                                   # this run collected part of the suite: collect all of it
        out = tmp_path / "marks.json"
        proc = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
                               str(TEST_DIR)], cwd=REPO, env=_strict_env(PIP_TEST_MARKS_OUT=str(out)),
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, "the suite does not collect cleanly:\n" + proc.stdout[-6000:] + proc.stderr
        problems = json.loads(out.read_text())
    bad = {nodeid: why for nodeid, why in problems.items() if why}
    assert not bad, "\n".join(f"{nodeid}: {'; '.join(why)}" for nodeid, why in bad.items())
    collected = {(REPO / nodeid.split("::")[0]).resolve() for nodeid in problems}
    assert not _test_files() - collected, f"test files with no collected test: {_test_files() - collected}"


FIXTURE_TESTS = '''
import pytest

def test_passes():
    pass

def test_skips_in_call():
    pytest.skip("reason-call")

@pytest.fixture
def skipping():
    pytest.skip("reason-fixture")

def test_skips_in_fixture(skipping):
    pass

@pytest.mark.skipif(True, reason="reason-marker")
def test_skip_marker():
    pass

@pytest.mark.xfail(strict=True, reason="a documented known defect")
def test_strict_xfail():
    assert False

@pytest.mark.xfail(strict=False, reason="lax")
def test_lax_xfail():
    assert False

def test_imperative_xfail():
    pytest.xfail("reason-imperative")

@pytest.mark.shared_data("/nonexistent/pip-shared-data-for-the-hook-test")
def test_missing_shared_data():
    pass
'''


def _run_fixture_suite(tmp_path: Path, env: dict[str, str], *args: str) -> tuple[int, dict[str, str], str]:
    """Run the throw-away suite under test/conftest.py (loaded as a plugin); returns rc, {test: outcome}, text."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    (tmp_path / "pytest.ini").write_text("[pytest]\nxfail_strict = true\nmarkers =\n    shared_data(*paths): x\n")
    (tmp_path / "test_cases.py").write_text(FIXTURE_TESTS)
    (tmp_path / "test_module_skip.py").write_text(
        'import pytest\npytest.importorskip("pip_no_such_module_for_the_hook_test")\n\ndef test_never():\n    pass\n')
    env["PYTHONPATH"] = os.pathsep.join([str(TEST_DIR), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    xml = tmp_path / "junit.xml"
    proc = subprocess.run([sys.executable, "-m", "pytest", "-p", "conftest", "-p", "no:cacheprovider", "-rA",
                           "-c", str(tmp_path / "pytest.ini"), "--rootdir", str(tmp_path), "--junitxml", str(xml),
                           "--continue-on-collection-errors",
                           *args, str(tmp_path)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    text = proc.stdout + proc.stderr
    outcomes = {}
    for case in ElementTree.parse(xml).iter("testcase"):
        kids = {child.tag: child for child in case}
        if "error" in kids or "failure" in kids:
            outcome = "ERROR" if "error" in kids else "FAILED"
        elif "skipped" in kids:
            outcome = "XFAIL" if kids["skipped"].get("type") == "pytest.xfail" else "SKIPPED"
        else:
            outcome = "PASSED"
        outcomes[case.get("name")] = outcome
    return proc.returncode, outcomes, text


def test_strict_hook_fails_every_kind_of_skip(tmp_path):
    marks = tmp_path / "marks.json"
    rc, outcomes, text = _run_fixture_suite(tmp_path / "suite", _strict_env(PIP_TEST_MARKS_OUT=str(marks)))
    flagged = {nodeid.split("::")[-1] for nodeid, why in json.loads(marks.read_text()).items() if why}
    assert flagged == {"test_skip_marker", "test_lax_xfail"}, "the marker check the suite is held to"
    assert rc == 1, text
    assert outcomes == {
        "test_passes": "PASSED", "test_strict_xfail": "XFAIL",              # the only allowed non-pass
        "test_skips_in_call": "FAILED", "test_lax_xfail": "FAILED", "test_imperative_xfail": "FAILED",
        "test_skips_in_fixture": "ERROR", "test_skip_marker": "ERROR", "test_missing_shared_data": "ERROR",
        "test_module_skip": "ERROR",                                          # importorskip at collection
    }, text
    for reason in ("reason-call", "reason-fixture", "reason-marker", "reason-imperative",
                   "pip_no_such_module_for_the_hook_test", "PIP_SHARED_DIR"):
        assert reason in text, (reason, text)


def test_developer_opt_out_allows_skips_but_not_under_ci(tmp_path):
    env = _strict_env(PIP_TEST_STRICT="0")
    env.pop("CI", None)
    _, outcomes, text = _run_fixture_suite(tmp_path / "dev", env, "-k", "skips_in_call or missing_shared")
    assert outcomes == {"test_skips_in_call": "SKIPPED", "test_module_skip": "SKIPPED",
                        "test_missing_shared_data": "ERROR"}, text         # missing shared data: never a skip
    rc, outcomes, text = _run_fixture_suite(tmp_path / "ci", dict(env, CI="true"), "-k", "skips_in_call")
    assert rc == 1 and outcomes == {"test_skips_in_call": "FAILED", "test_module_skip": "ERROR"}, text
