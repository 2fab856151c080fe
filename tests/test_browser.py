"""A lesson as a student meets it: the students' JupyterLab in a real (headless) browser.

JupyterLab starts on a copy of lessons/ (a free local port, a token) with the students'
configuration (`make student-config`: nbgrader's instructor tools and the news prompt off),
and headless Chromium, driven by Playwright, opens lesson 01, runs all its cells through
the menu and looks at what the page shows. Lesson 01 is there completed (the instructor's
solution, as a student's finished notebook would be), so no cell may show an error. The
browser is Debian's chromium, given by path: nothing is downloaded. Where it is missing the
test is skipped; .ci/run installs it.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
L1 = "01_value_iteration"
CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync"]

pytestmark = pytest.mark.skipif(not CHROMIUM.is_file(), reason="Debian's chromium is not installed (.ci/run does)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory):
    base = tmp_path_factory.mktemp("lab")
    config = base / "student-jupyter"
    done = subprocess.run(["make", "-s", "student-config", f"STUDENT_CONFIG={config}", f"PY={sys.executable}",
                           f"VENV={Path(sys.executable).parent.parent}"], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    # every cell rendered, not only those in view, so the page can be read top to bottom
    settings = config / "lab" / "user-settings" / "@jupyterlab" / "notebook-extension"
    settings.mkdir(parents=True)
    (settings / "tracker.jupyterlab-settings").write_text('{"windowingMode": "none"}')
    root = base / "lessons"
    shutil.copytree(REPO / "lessons", root)
    shutil.copyfile(REPO / "solutions" / L1 / f"{L1}.ipynb", root / L1 / f"{L1}.ipynb")  # completed
    port, token = _free_port(), "rlcourse-test-token"
    env = {**os.environ, "JUPYTER_CONFIG_DIR": str(config), "RLCOURSE_FAST": "1",
           "JUPYTER_RUNTIME_DIR": str(base / "runtime"), "JUPYTER_DATA_DIR": str(base / "data")}
    env.pop("MPLBACKEND", None)  # the notebook's own inline backend, as for a student
    server = subprocess.Popen(
        [str(Path(sys.executable).parent / "jupyter"), "lab", "--no-browser", f"--port={port}", "--ip=127.0.0.1",
         f"--ServerApp.token={token}", f"--ServerApp.root_dir={root}", "--allow-root"],
        env=env, stdout=subprocess.DEVNULL, stderr=open(base / "lab.log", "wb"))
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(f"{url}/api/status?token={token}", timeout=2):
                break
        except OSError:
            time.sleep(0.5)
    else:
        server.kill()
        pytest.fail(f"JupyterLab did not start: {(base / 'lab.log').read_text()[-2000:]}")
    yield url, token, root
    server.terminate()
    try:
        server.wait(20)
    except subprocess.TimeoutExpired:
        server.kill()


def test_lesson_01_runs_in_the_students_jupyterlab(lab) -> None:
    sync_playwright = pytest.importorskip("playwright.sync_api").sync_playwright
    url, token, root = lab
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(f"{url}/lab/tree/{L1}/{L1}.ipynb?token={token}")
            page.locator(".jp-Notebook .jp-Cell").first.wait_for(timeout=120_000)
            page.get_by_text("Python 3 (ipykernel) | Idle").wait_for(timeout=120_000)  # the kernel is up
            # the students' lab: no instructor tools in the menus, the Validate button kept
            menus = page.locator(".lm-MenuBar-itemLabel").all_inner_texts()
            assert "Nbgrader" not in menus and "Formgrader" not in menus, menus
            assert page.locator(".jp-NotebookPanel-toolbar").get_by_text("Validate").count() >= 1
            page.locator(".lm-MenuBar-itemLabel", has_text="Run").click()
            page.locator(".lm-Menu-itemLabel").get_by_text("Run All Cells", exact=True).click()
            # done: every code cell ran, or a cell failed (Run All then stops) and nothing is running
            page.wait_for_function(
                """() => {
                    const prompts = [...document.querySelectorAll('.jp-CodeCell .jp-InputPrompt')];
                    const ran = prompts.length > 0 && prompts.every(p => /\\[\\d+\\]/.test(p.textContent));
                    const busy = prompts.some(p => p.textContent.includes('*'));
                    return ran || (!busy && document.querySelector('.jp-OutputArea-output[data-mime-type='
                        + '"application/vnd.jupyter.stderr"]') !== null);
                }""", timeout=300_000, polling=1000)
            unrun = [t for t in page.locator(".jp-CodeCell .jp-InputPrompt").all_inner_texts() if "[ ]" in t]
            shown = page.locator('.jp-OutputArea-output[data-mime-type="application/vnd.jupyter.stderr"]')
            errors = [t for t in shown.all_inner_texts() if "Traceback" in t or "Error" in t]
            assert errors == [], errors[:2]
            assert unrun == [], f"{len(unrun)} cells did not run"
            figures = page.locator(".jp-OutputArea-output img[src^='data:image/png']")
            assert figures.count() >= 3
            assert min(figures.evaluate_all("imgs => imgs.map(i => i.naturalWidth)")) > 100  # drawn, not broken
            before = (root / L1 / f"{L1}.ipynb").stat().st_mtime_ns
            page.keyboard.press("Control+s")  # what the student would hand in
            deadline = time.monotonic() + 30
            while (root / L1 / f"{L1}.ipynb").stat().st_mtime_ns == before and time.monotonic() < deadline:
                time.sleep(0.2)
        finally:
            browser.close()
    saved = json.loads((root / L1 / f"{L1}.ipynb").read_text(encoding="utf-8"))
    outputs = [o for c in saved["cells"] if c["cell_type"] == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o["output_type"] == "error"]
    assert sum("image/png" in o.get("data", {}) for o in outputs) >= 3
