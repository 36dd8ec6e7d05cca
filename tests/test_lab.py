"""``make lab ARGS=...`` passes its options to JupyterLab, which starts and serves the notebooks.

In a container as root, JupyterLab refuses to start without ``--allow-root``; the slow
test starts it the way docs/notebooks.md says (``make lab ARGS="--allow-root --no-browser
--port N"``, plus a token), asks its contents API for the project's root (the README,
``notebooks/`` and ``figures/`` side by side) and for the notebook folder, then stops it.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import time
import urllib.error
import urllib.request

import pytest

from ems_core import paths
from ems_core.cli import notebooks_in_order

#: JupyterLab starts in a few seconds; a loaded 2-core machine and the Makefile's
#: venv check (a no-op pip install when the lock is newer than the stamp) take longer.
START_TIMEOUT_S = 120.0
#: how long a stopped server may take to exit after SIGTERM before it is killed
STOP_TIMEOUT_S = 20.0

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="needs make")


def test_make_lab_appends_args_to_the_jupyter_command():
    r = subprocess.run(["make", "-n", "lab", "ARGS=--allow-root --port 1234"], cwd=paths.PROJECT_DIR,
                       capture_output=True, text=True, check=True)
    assert "jupyter lab --notebook-dir=. --allow-root --port 1234" in r.stdout


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get_json(url: str, token: str):
    req = urllib.request.Request(url, headers={"Authorization": f"token {token}"})
    with urllib.request.urlopen(req, timeout=5) as resp:
        return json.load(resp)


@pytest.mark.slow
def test_make_lab_starts_with_args_and_lists_the_notebooks(tmp_path):
    port, token = _free_port(), secrets.token_hex(16)
    args = (f"--allow-root --no-browser --port {port} --ServerApp.ip=127.0.0.1 "
            f"--ServerApp.port_retries=0 --IdentityProvider.token={token}")
    env = {**os.environ,
           "JUPYTER_RUNTIME_DIR": str(tmp_path / "runtime"),  # no server files left in ~
           "JUPYTER_CONFIG_DIR": str(tmp_path / "config")}  # no user configuration
    log = (tmp_path / "lab.log").open("w")
    server = subprocess.Popen(["make", "lab", f"ARGS={args}"], cwd=paths.PROJECT_DIR, env=env,
                              stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        listing = None
        while listing is None:
            assert server.poll() is None, f"make lab exited:\n{(tmp_path / 'lab.log').read_text()}"
            assert time.monotonic() < deadline, f"no answer on port {port}:\n{(tmp_path / 'lab.log').read_text()}"
            try:
                # --notebook-dir=.: the server's root is the project, the README and figures/ beside notebooks/
                listing = _get_json(f"http://127.0.0.1:{port}/api/contents", token)
            except (urllib.error.URLError, ConnectionError):
                time.sleep(0.5)
        assert {"README.md", "notebooks", "figures", "docs"} <= {item["name"] for item in listing["content"]}
        listing = _get_json(f"http://127.0.0.1:{port}/api/contents/notebooks", token)
        names = {item["name"] for item in listing["content"] if item["type"] == "notebook"}
        expected = {nb.name for nb in notebooks_in_order()}
        assert expected and expected <= names
        with pytest.raises(urllib.error.HTTPError) as e:  # the token is required
            _get_json(f"http://127.0.0.1:{port}/api/contents", "wrong")
        e.value.close()  # an HTTPError holds the response open
        assert e.value.code == 403
    finally:
        os.killpg(server.pid, signal.SIGTERM)  # make and the jupyter server it started
        try:
            server.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(server.pid, signal.SIGKILL)
            server.wait()
        log.close()
