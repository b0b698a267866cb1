"""report.html and index.html, checked in a real browser: headless Chromium, driven over the
DevTools protocol on a pipe (no network), loads each page and reports what it shows — the tables,
every image loaded, and no console error. Without Chromium the browser tests fail in CI and are
skipped elsewhere (``apt-get install chromium``)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: P1 as in the main command, and P2 cut to 5 s (the test's time): two experiments, one command
EXPERIMENTS = ("p1_formation", "p2_short")


def chromium() -> str:
    found = shutil.which("chromium") or shutil.which("chromium-browser") or \
        shutil.which("google-chrome")
    if found is None:
        if os.environ.get("CI"):
            pytest.fail("headless Chromium is missing (.ci/run installs it: apt-get install "
                        "chromium)")
        pytest.skip("no chromium on this machine (CI unset): apt-get install chromium")
    return found


class Browser:
    """Chromium with ``--remote-debugging-pipe``: commands on fd 3, answers on fd 4."""

    def __init__(self, exe: str) -> None:
        self.profile = tempfile.mkdtemp(prefix="hil-chromium-")
        to_child_r, self._to_child = os.pipe()
        self._from_child, from_child_w = os.pipe()
        hi_r, hi_w = os.dup(to_child_r), os.dup(from_child_w)

        def fds() -> None:  # in the child: the pipe ends where Chromium looks for them
            os.dup2(hi_r, 3)
            os.dup2(hi_w, 4)

        self.proc = subprocess.Popen(
            [exe, "--headless", "--no-sandbox", "--disable-gpu", "--remote-debugging-pipe",
             f"--user-data-dir={self.profile}", "--no-first-run", "--disable-extensions",
             "--host-resolver-rules=MAP * ~NOTFOUND", "--window-size=1280,1600",
             "about:blank"],
            close_fds=False, preexec_fn=fds, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        for fd in (to_child_r, from_child_w, hi_r, hi_w):
            os.close(fd)
        self._buf = b""
        self._id = 0
        self.events: list[dict[str, Any]] = []

    def _read_one(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buf:
            if time.monotonic() > deadline:
                raise TimeoutError("chromium did not answer")
            chunk = os.read(self._from_child, 1 << 20)
            if not chunk:
                raise ConnectionError("chromium closed its pipe")
            self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        msg: dict[str, Any] = json.loads(raw)
        return msg

    def call(self, method: str, session: str | None = None, timeout_s: float = 20.0,
             **params: Any) -> dict[str, Any]:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self._to_child, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while True:
            got = self._read_one(deadline)
            if got.get("id") == self._id:
                if "error" in got:
                    raise RuntimeError(f"{method}: {got['error']}")
                result: dict[str, Any] = got.get("result", {})
                return result
            self.events.append(got)

    def wait_event(self, method: str, timeout_s: float = 20.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        for i, ev in enumerate(self.events):
            if ev.get("method") == method:
                return self.events.pop(i)
        while True:
            got = self._read_one(deadline)
            if got.get("method") == method:
                return got
            self.events.append(got)

    def open(self, url: str) -> dict[str, Any]:
        """Load ``url`` in a new page; what it shows, and the errors it logged."""
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for domain in ("Page", "Runtime", "Log"):
            self.call(f"{domain}.enable", session)
        self.events.clear()
        self.call("Page.navigate", session, url=url)
        self.wait_event("Page.loadEventFired")
        shown = self.call("Runtime.evaluate", session, returnByValue=True, expression="""
            JSON.stringify({
              title: document.title,
              tables: [...document.querySelectorAll('table')].map(t => t.id || ''),
              rows: Object.fromEntries([...document.querySelectorAll('table[id]')].map(
                t => [t.id, t.querySelectorAll('tbody tr').length])),
              images: [...document.images].map(i => ({alt: i.alt, ok: i.complete &&
                                                      i.naturalWidth > 0})),
              links: [...document.querySelectorAll('a')].map(a => a.getAttribute('href')),
              text: document.body.innerText.slice(0, 20000)})""")["result"]["value"]
        page: dict[str, Any] = json.loads(shown)
        page["errors"] = [ev for ev in self.events if _is_error(ev)]
        page["session"] = session
        return page

    def screenshot(self, session: str, path: Path) -> None:
        import base64

        shot = self.call("Page.captureScreenshot", session, format="png",
                         captureBeyondViewport=True)
        path.write_bytes(base64.b64decode(shot["data"]))

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout_s=5)
        except (OSError, RuntimeError, TimeoutError, ConnectionError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        os.close(self._to_child)
        os.close(self._from_child)
        shutil.rmtree(self.profile, ignore_errors=True)


def _is_error(ev: dict[str, Any]) -> bool:
    method, params = ev.get("method", ""), ev.get("params", {})
    if method == "Runtime.exceptionThrown":
        return True
    if method == "Runtime.consoleAPICalled":
        return params.get("type") in ("error", "assert")
    if method == "Log.entryAdded":
        return params.get("entry", {}).get("level") == "error"
    return False


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> Path:
    """The README's main command's form (several experiments, --out DIR), two experiments."""
    out = tmp_path_factory.mktemp("results")
    p2 = tmp_path_factory.mktemp("exp") / "p2_short.yaml"
    p2.write_text(f"extends: {ROOT / 'experiments/p2_three_robots.yaml'}\n"
                  "experiment: p2_short\nduration_s: 5\n", encoding="utf-8")
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run",
                           str(ROOT / "experiments/p1_formation.yaml"), str(p2),
                           "--backend", "sim", "--out", str(out)],
                          capture_output=True, text=True, timeout=600, cwd=ROOT,
                          env={**os.environ, "MPLBACKEND": "Agg"})
    # 5 s of P2 is too short for its convergence check: exit 1, and the page shows the FAIL
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    for exp in EXPERIMENTS:
        assert json.loads((out / exp / "summary.json").read_text())["status"] == "completed"
    return out


@pytest.fixture(scope="module")
def browser() -> Any:
    b = Browser(chromium())
    yield b
    b.close()


def test_run_writes_a_report_per_experiment_and_an_index(results):
    assert (results / "index.html").is_file()
    for exp in EXPERIMENTS:
        page = results / exp / "report.html"
        text = page.read_text(encoding="utf-8")
        assert "<script" not in text and "http://" not in text and "https://" not in text
        assert "data:image/png;base64," in text  # plots embedded: the page stands alone


def test_report_accepts_a_folder_of_experiments(results):
    (results / "index.html").unlink()
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "report", str(results)],
                          capture_output=True, text=True, timeout=300, cwd=ROOT,
                          env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    assert (results / "index.html").is_file()
    for exp in EXPERIMENTS:
        assert f"{results / exp / 'report.html'}" in proc.stdout


def test_report_of_a_folder_without_results_says_so(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "report", str(tmp_path)],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2 and "no summary.json" in proc.stderr


def test_the_index_and_every_report_load_in_chromium(results, browser):
    index = browser.open((results / "index.html").as_uri())
    assert index["errors"] == []
    assert index["rows"]["experiments"] == len(EXPERIMENTS)
    for exp in EXPERIMENTS:
        name = exp
        assert f"{name}/report.html" in index["links"]
        page = browser.open((results / name / "report.html").as_uri())
        assert page["errors"] == [], page["errors"]
        summary = json.loads((results / name / "summary.json").read_text())
        for table in ("metrics", "checks", "runs", "verifier"):
            assert table in page["tables"], (name, table, page["tables"])
        assert page["rows"]["runs"] == len(summary["runs"])
        assert page["rows"]["checks"] == len(summary["checks"])
        pngs = sorted(p.stem for p in (results / name).glob("*.png"))
        assert pngs and sorted(i["alt"] for i in page["images"]) == pngs
        assert all(i["ok"] for i in page["images"]), page["images"]
        assert "The experiment as run" in page["text"] and f"experiment: {name}" in page["text"]
        if name == "p1_formation" and os.environ.get("HIL_SCREENSHOT"):
            browser.screenshot(page["session"], Path(os.environ["HIL_SCREENSHOT"]))
