import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory):
    """Compiled libraries of the test session go to a private cache folder, one for all the session's workers
    (pytest-xdist gives each worker its own temporary folder under a common one; a worker about to build a library
    another worker is building waits for that build and loads it)."""
    # the session's libraries built at -O1 (about half of gcc's time; they run about 10 % slower, which no test
    # measures: speed lives in benchmarks/), unless the caller chose the flags
    os.environ.setdefault("CALIBOPT_CFLAGS", "-O1")
    if "CALIBOPT_CACHE_DIR" not in os.environ:
        base = tmp_path_factory.getbasetemp()
        shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
        (shared / "calibopt-cache").mkdir(exist_ok=True)
        os.environ["CALIBOPT_CACHE_DIR"] = str(shared / "calibopt-cache")
    yield


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def paper_out(tmp_path_factory) -> Path:
    """The paper study (Fig. 3) run once per test session by the CLI, as a user would: its output folder."""
    from calibopt.cli import main

    out = tmp_path_factory.mktemp("run") / "paper"
    assert main(["run", str(REPO / "studies" / "paper_fig3.yaml"), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def paper_results(paper_out) -> dict:
    """``results.json`` of :func:`paper_out`."""
    import json

    return json.loads((paper_out / "results.json").read_text())


@pytest.fixture
def run_threads_racing():
    """``run(targets)``: each callable in a thread of its own, the interpreter switching between them as often as it
    can (a race between two steps of one thread shows up), every thread joined."""
    import threading

    def run(targets):
        threads = [threading.Thread(target=t) for t in targets]
        old = sys.getswitchinterval()
        sys.setswitchinterval(1e-6)
        try:
            for t in threads:
                t.start()
            for t in threads:
                t.join()
        finally:
            sys.setswitchinterval(old)

    return run
