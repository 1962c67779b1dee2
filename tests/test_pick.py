"""``softsense pick`` end to end: a real headless Chromium clicks candidate dots and saves.

The browser is Debian's ``chromium`` (``make test`` installs it where apt-get exists), driven
through the Chrome DevTools Protocol over ``--remote-debugging-pipe``: CDP messages are
NUL-terminated JSON on the browser's file descriptors 3 (in) and 4 (out), here the child's
stdin/stdout moved there by ``/bin/sh``. No WebSocket, no port, no extra package. Clicks are
``Input.dispatchMouseEvent`` presses at a dot's centre on screen, so they go through the
browser's hit testing and fire real DOM click events.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import socket
import subprocess
import tempfile
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from softsense.data.motion import PROFILES as MOTION_PROFILES
from softsense.data.motion import dataset_meta
from softsense.placement import PlacementData
from softsense.placement.baselines import ManualPlacement
from softsense.placement.placement import Placement
from softsense.robots.library import make_robot
from softsense.sensing.candidates import choose_candidates
from softsense.viz.frames import project
from softsense.viz.pick import build_pick_data, picker_candidates, serve_picker

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ROBOT = "biped2d"
BUDGET = 3
MOTION_S = 0.2  # a short video keeps the server start at a few seconds


class CDPError(RuntimeError):
    """A CDP command answered with an error, or the browser went silent."""


class Chromium:
    """Headless Chromium with one page, driven through CDP over ``--remote-debugging-pipe``."""

    def __init__(self, width: int = 1280, height: int = 900, timeout: float = 20.0) -> None:
        self.timeout = timeout
        self.profile = tempfile.mkdtemp(prefix="softsense-chromium-")
        self.log = open(Path(self.profile) / "stderr.log", "wb")  # noqa: SIM115 (closed in close)
        args = [
            CHROMIUM,
            "--headless",
            "--no-sandbox",  # root in CI
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--disable-extensions",
            "--disable-background-networking",
            "--no-first-run",
            "--no-default-browser-check",
            "--mute-audio",
            f"--user-data-dir={self.profile}",
            f"--window-size={width},{height}",
            "--remote-debugging-pipe",
            "about:blank",
        ]
        # The pipe protocol reads fd 3 and writes fd 4: move our stdin/stdout pipes there.
        self.proc = subprocess.Popen(
            ["/bin/sh", "-c", 'exec 3<&0 4>&1 0</dev/null 1>&2; exec "$@"', "sh", *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self.log,
            start_new_session=True,
        )
        self._next_id = 0
        self._replies: dict[int, queue.Queue] = {}
        self._events: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.session: str | None = None
        try:
            target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
            self.session = self.send(
                "Target.attachToTarget", {"targetId": target, "flatten": True}
            )["sessionId"]
            self.call("Page.enable")
            self.call("Runtime.enable")
        except Exception:
            self.close()
            raise

    def _read(self) -> None:
        buf = b""
        while True:
            chunk = self.proc.stdout.read1(65536)
            if not chunk:
                return
            buf += chunk
            *messages, buf = buf.split(b"\0")
            for raw in messages:
                msg = json.loads(raw)
                if "id" in msg and msg["id"] in self._replies:
                    self._replies[msg["id"]].put(msg)
                else:
                    self._events.put(msg)

    def send(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        """One CDP command (to the browser, or to ``session``); returns its result."""
        with self._lock:
            self._next_id += 1
            mid = self._next_id
            box: queue.Queue = queue.Queue()
            self._replies[mid] = box
            msg = {"id": mid, "method": method, "params": params or {}}
            if session:
                msg["sessionId"] = session
            self.proc.stdin.write(json.dumps(msg).encode() + b"\0")
            self.proc.stdin.flush()
        try:
            reply = box.get(timeout=self.timeout)
        except queue.Empty:
            raise CDPError(f"no answer to {method} within {self.timeout} s") from None
        finally:
            self._replies.pop(mid, None)
        if "error" in reply:
            raise CDPError(f"{method}: {reply['error']}")
        return reply.get("result", {})

    def call(self, method: str, params: dict | None = None) -> dict:
        """A CDP command to the page."""
        return self.send(method, params, session=self.session)

    def eval(self, expression: str):
        """Evaluate JS in the page (promises awaited) and return its JSON value."""
        r = self.call(
            "Runtime.evaluate",
            {"expression": expression, "returnByValue": True, "awaitPromise": True},
        )
        if "exceptionDetails" in r:
            raise CDPError(f"JS error in {expression!r}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def wait_for(self, expression: str, timeout: float = 10.0):
        """Poll a JS expression until it is truthy; return its value."""
        deadline = time.monotonic() + timeout
        while True:
            value = self.eval(expression)
            if value:
                return value
            if time.monotonic() > deadline:
                raise CDPError(f"timed out waiting for {expression!r}")
            time.sleep(0.05)

    def goto(self, url: str) -> None:
        self.call("Page.navigate", {"url": url})
        self.wait_for(f"location.href === {json.dumps(url)} && document.readyState === 'complete'")

    def click_at(self, x: float, y: float) -> None:
        """A left mouse click at viewport CSS pixel (x, y)."""
        for kind in ("mousePressed", "mouseReleased"):
            self.call(
                "Input.dispatchMouseEvent",
                {"type": kind, "x": x, "y": y, "button": "left", "clickCount": 1},
            )

    def click(self, selector: str) -> None:
        """Scroll ``selector`` into view and click its centre like a person would."""
        box = self.eval(
            f"(() => {{ const el = document.querySelector({json.dumps(selector)});"
            " el.scrollIntoView({block: 'center', inline: 'center'});"
            " const r = el.getBoundingClientRect();"
            " return [r.left + r.width / 2, r.top + r.height / 2]; })()"
        )
        self.click_at(*box)

    def screenshot(self, path: str | Path) -> Path:
        import base64

        data = self.call("Page.captureScreenshot", {"format": "png"})["data"]
        path = Path(path)
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        """Kill the browser (its whole process group) and remove its profile."""
        try:
            os.killpg(self.proc.pid, 9)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
        for f in (self.proc.stdin, self.proc.stdout, self.log):
            try:
                f.close()
            except OSError:
                pass
        shutil.rmtree(self.profile, ignore_errors=True)


def _require_chromium() -> None:
    # Not a skip: a missing browser is a missing install step, and must show up as a failure.
    if CHROMIUM is None:
        pytest.fail("chromium is not installed: `make test` installs Debian's chromium package")


@pytest.fixture(scope="module")
def video_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("pick-video")


@pytest.fixture(scope="module")
def browser():
    _require_chromium()
    b = Chromium()
    try:
        yield b
    finally:
        b.close()


def _post(url: str, body: dict | bytes, content_type: str = "application/json"):
    data = body if isinstance(body, bytes) else json.dumps(body).encode()
    req = urllib.request.Request(url + "save", data=data, method="POST")
    req.add_header("Content-Type", content_type)
    return urllib.request.urlopen(req, timeout=10)


def _free_dots(browser: Chromium, count: int, apart: float = 40.0) -> list[int]:
    """``count`` candidates at least ``apart`` CSS px from each other whose dot centre
    hit-tests to the dot itself (so a click there lands on it, even once the chosen dots
    grow)."""
    hits = browser.eval(
        "Array.from(document.querySelectorAll('.cand')).map(el => {"
        " const r = el.getBoundingClientRect();"
        " const x = r.left + r.width / 2, y = r.top + r.height / 2;"
        " return document.elementFromPoint(x, y) === el ? [Number(el.dataset.index), x, y] : null;"
        "}).filter(h => h)"
    )
    assert len(hits) > 300, "most candidate dots should be clickable"
    picked: list[list[float]] = []
    for h in hits[:: max(1, len(hits) // 50)] + hits:
        if all(np.hypot(h[1] - p[1], h[2] - p[2]) >= apart for p in picked):
            picked.append(h)
        if len(picked) == count:
            return [int(p[0]) for p in picked]
    raise AssertionError(f"fewer than {count} dots lie {apart} px apart")


def test_person_clicks_sensors_and_saves(tmp_path, video_cache, browser):
    out = tmp_path / "study" / f"{ROBOT}-tau{BUDGET}.json"
    server = serve_picker(
        ROBOT,
        BUDGET,
        out,
        port=0,
        participant="tester",
        exit_after_save=True,
        timeout_s=120,
        motion_s=MOTION_S,
        cache_dir=video_cache,
    )
    try:
        browser.goto(server.url)
        counter = "document.getElementById('counter').textContent"
        save_disabled = "document.getElementById('save').disabled"
        assert browser.eval(counter) == f"0 of {BUDGET} chosen"
        assert browser.eval("document.querySelectorAll('.cand').length") == 400
        assert browser.eval("document.getElementById('motion').naturalWidth") > 0
        assert "strain sensors" in browser.eval("document.getElementById('task').textContent")

        picks = _free_dots(browser, BUDGET + 1)
        # A click toggles: choose and un-choose one dot.
        browser.click(f"#cand-{picks[-1]}")
        assert browser.eval(counter) == f"1 of {BUDGET} chosen"
        browser.click(f"#cand-{picks[-1]}")
        assert browser.eval(counter) == f"0 of {BUDGET} chosen"

        for k, i in enumerate(picks[:BUDGET]):
            assert browser.eval(save_disabled) is True, f"Save enabled at {k} of {BUDGET}"
            browser.click(f"#cand-{i}")
            assert browser.eval(counter) == f"{k + 1} of {BUDGET} chosen"
            assert browser.eval(f"document.getElementById('cand-{i}').classList.contains('on')")
        assert browser.eval(save_disabled) is False
        # A further dot is refused while N are chosen.
        browser.click(f"#cand-{picks[-1]}")
        assert browser.eval(counter) == f"{BUDGET} of {BUDGET} chosen"
        assert not out.exists()

        browser.click("#save")
        status = browser.wait_for(
            "(t => t.startsWith('saved to') && t)(document.getElementById('status').textContent)"
        )
        assert status == f"saved to {out.resolve()}"
        assert server.wait(timeout=10), "the server should stop by itself after the save"
    finally:
        server.stop()

    p = Placement.load(out)
    assert p.indices == sorted(picks[:BUDGET])
    assert p.budget == BUDGET and p.strategy == "manual" and p.robot == ROBOT
    robot = make_robot(ROBOT)
    cand = choose_candidates(robot.num_particles, 400, seed=0, exclude=robot.clamped_indices)
    np.testing.assert_allclose(p.rest_positions, robot.x[cand[p.indices]], atol=1e-6)
    assert p.settings["tool"] == "softsense pick"
    assert p.settings["participant"] == "tester"
    assert p.settings["particles"] == cand[p.indices].tolist()
    # The file is what `softsense experiment --manual-dir` accepts for this robot's dataset.
    meta = dataset_meta(robot, MOTION_PROFILES["quick"])
    data = PlacementData(
        readings=np.zeros((4, 400, 4), np.float32),
        rest_positions=np.asarray(meta["candidate_rest_positions"]),
        robot=ROBOT,
    )
    assert ManualPlacement(out).fit(data, BUDGET).indices == p.indices
    # Stopped means stopped: nothing answers on the port any more.
    with pytest.raises(OSError):
        urllib.request.urlopen(server.url, timeout=2)


def test_server_validates_and_listens_on_loopback_only(tmp_path, video_cache):
    out = tmp_path / "picked.json"
    with serve_picker(ROBOT, BUDGET, out, motion_s=MOTION_S, cache_dir=video_cache) as server:
        assert server.host == "127.0.0.1"
        assert server._httpd.socket.getsockname()[0] == "127.0.0.1"
        assert server.port > 0 and server.url == f"http://127.0.0.1:{server.port}/"
        page = urllib.request.urlopen(server.url, timeout=10).read().decode()
        assert f"0 of {BUDGET} chosen" in page and "https://" not in page  # self-contained

        bad = [
            {"indices": [1, 2]},  # too few
            {"indices": [1, 2, 3, 4]},  # too many
            {"indices": [5, 5, 7]},  # duplicates
            {"indices": [0, 1, 400]},  # out of range
            {"indices": [0, 1, True]},  # not integers
            {"nothing": 1},
        ]
        for body in bad:
            with pytest.raises(urllib.error.HTTPError) as e:
                _post(server.url, body)
            assert e.value.code == 400, body
            assert json.loads(e.value.read())["ok"] is False
        with pytest.raises(urllib.error.HTTPError) as e:
            _post(server.url, b"{not json")
        assert e.value.code == 400
        with pytest.raises(urllib.error.HTTPError) as e:  # a cross-site form post
            _post(server.url, b'{"indices": [0, 1, 2]}', content_type="text/plain")
        assert e.value.code == 415
        assert not out.exists() and not server.saved

        # A good POST is written (the server keeps running without exit_after_save).
        answer = json.loads(_post(server.url, {"indices": [9, 3, 6]}).read())
        assert answer["ok"] and answer["path"] == str(out.resolve())
        assert Placement.load(out).indices == [3, 6, 9]
        assert server.running
    assert not server.running


def test_port_in_use_is_a_clean_error(tmp_path, video_cache):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        with pytest.raises(ValueError, match="cannot listen"):
            serve_picker(ROBOT, 2, tmp_path / "x.json", port=s.getsockname()[1], motion_s=0)


def test_page_data_uses_dataset_candidates_and_projects_3d():
    with pytest.raises(ValueError, match="budget"):
        build_pick_data(ROBOT, 0, motion_s=0)
    robot = make_robot("arm3d")
    data = build_pick_data("arm3d", 4, motion_s=0)
    cand = choose_candidates(robot.num_particles, 400, seed=0, exclude=robot.clamped_indices)
    np.testing.assert_array_equal(data.candidates, cand)
    np.testing.assert_array_equal(picker_candidates(robot), cand)
    assert not np.isin(cand, robot.clamped_indices).any()
    assert data.rest_positions.shape == (400, 3) and data.video is None
    # The dots follow the oblique projection: +x to the right, +y up on the picture.
    uv, depth = project(robot.x)
    order = np.argsort(uv[cand, 0])
    assert np.all(np.diff(data.dots[order, 0]) >= 0)
    order = np.argsort(uv[cand, 1])
    assert np.all(np.diff(data.dots[order, 1]) <= 0)
    np.testing.assert_allclose(data.dots[:, 2], depth[cand])


def test_pick_cli_parses(tmp_path):
    from softsense.cli import build_parser

    args = build_parser().parse_args(["pick", ROBOT, "--budget", "3", "--no-browser"])
    assert args.func.__name__ == "cmd_pick"
    assert args.budget == 3 and args.out is None and args.port == 0
    assert args.exit_after_save is True and args.no_browser is True


# ---------------------------------------------------------------------------------------------
# Hostile requests (issue 15): each is a short 400/413, no traceback, and the server goes on.
# ---------------------------------------------------------------------------------------------


def _raw(port: int, request: bytes, timeout: float = 10.0) -> tuple[int, dict]:
    """Send ``request`` bytes on a fresh loopback connection; (status, JSON body) of the
    answer, read until the server closes or the answer's Content-Length is complete."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(request)
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
        head, _, body = data.partition(b"\r\n\r\n")
        lines = head.decode("latin-1").split("\r\n")
        headers = dict(line.split(": ", 1) for line in lines[1:] if ": " in line)
        n = int(headers.get("Content-Length", 0))
        while len(body) < n:
            chunk = s.recv(65536)
            if not chunk:
                break
            body += chunk
    return int(lines[0].split()[1]), json.loads(body)


def _post_raw(port: int, body: bytes, length: int | str | None = None) -> bytes:
    n = len(body) if length is None else length
    return (
        f"POST /save HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\n"
        f"Content-Length: {n}\r\n\r\n"
    ).encode() + body


HOSTILE = [
    ("5000-digit number", b'{"indices": [1' + b"1" * 5000 + b", 2, 3]}", None, 400),
    ("30000-deep arrays", b"[" * 30000 + b"]" * 30000, None, 400),
    ("10000-deep objects", b'{"a":' * 10000 + b"1" + b"}" * 10000, None, 400),
    ("bad UTF-8", b'{"indices": "\xff\xfe"}', None, 400),
    ("huge exponent", b'{"indices": [1e999999, 2, 3]}', None, 400),
    ("body above the cap", b"", 10**9, 413),
    ("5000-digit Content-Length", b"", "9" * 5000, 413),
    ("negative Content-Length", b"", -5, 400),
]


def test_hostile_posts_are_answered_and_the_server_keeps_serving(tmp_path, capfd):
    out = tmp_path / "picked.json"
    with serve_picker(ROBOT, BUDGET, out, motion_s=0) as server:
        for name, body, length, status in HOSTILE:
            code, answer = _raw(server.port, _post_raw(server.port, body, length))
            assert code == status, name
            assert answer["ok"] is False and len(answer["error"]) <= 200, name
            # Still serving: the page answers after each.
            assert urllib.request.urlopen(server.url, timeout=10).status == 200, name
        assert not out.exists()
        answer = json.loads(_post(server.url, {"indices": [4, 8, 2]}).read())
        assert answer["ok"] and Placement.load(out).indices == [2, 4, 8]
    err = capfd.readouterr().err
    assert "Traceback" not in err and "request failed" not in err, err


def test_silent_client_is_dropped_after_the_request_timeout(tmp_path, capfd):
    timeout = 0.5
    with serve_picker(
        ROBOT, BUDGET, tmp_path / "p.json", motion_s=0, request_timeout_s=timeout
    ) as server:
        for sent in (b"", b"POST /save HTTP/1.1\r\n", _post_raw(server.port, b'{"ind', 40)):
            with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
                s.sendall(sent)
                start = time.monotonic()
                # The server closes the connection: recv returns b"" (10 s bounds the wait; a
                # server without a timeout would hold the connection and recv would time out).
                assert s.recv(1024) == b"", sent
                assert time.monotonic() - start < 10 - 1, sent
        # Still serving.
        assert urllib.request.urlopen(server.url, timeout=10).status == 200
    assert "Traceback" not in capfd.readouterr().err
    with pytest.raises(ValueError, match="request_timeout_s must be > 0"):
        serve_picker(ROBOT, BUDGET, tmp_path / "q.json", motion_s=0, request_timeout_s=0)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"port": 99999}, r"port must be an integer in \[0, 65535\]"),
        ({"port": -1}, r"port must be an integer in \[0, 65535\]"),
        ({"motion_s": -1.0}, r"motion seconds must lie in \[0, 10\] s"),
        ({"motion_s": float("nan")}, r"motion seconds must lie in \[0, 10\] s"),
        ({"motion_s": 1e9}, r"motion seconds must lie in \[0, 10\] s"),
        ({"motion_s": 0, "timeout_s": float("inf")}, r"timeout_s must be a finite number"),
        ({"motion_s": 0, "request_timeout_s": -1}, r"request_timeout_s must be > 0"),
    ],
)
def test_bad_picker_arguments_are_value_errors(tmp_path, kwargs, match):
    out = tmp_path / "p.json"
    with pytest.raises(ValueError, match=match):
        serve_picker(ROBOT, BUDGET, out, **kwargs)
    assert not out.exists()


def _tiny_pick_data():
    """A `PickData` of 3 candidates without simulating anything (page tests only)."""
    from softsense.viz.pick import PickData

    return PickData(
        robot="biped2d",
        dim=2,
        budget=2,
        candidates=np.arange(3),
        rest_positions=np.zeros((3, 2)),
        dots=np.zeros((3, 3)),
        image="data:image/png;base64,",
        width=4,
        height=4,
        video=None,
        video_seconds=0.0,
    )


def test_page_files_are_package_data_inlined_into_one_page():
    from importlib.resources import files

    from softsense.viz.pick.page import ASSETS, asset, render_page

    for name in ASSETS:
        assert files("softsense.viz.pick").joinpath(name).read_text(encoding="utf-8") == asset(name)
    # Inlined as they are: a closing tag inside them would end the <style>/<script> early.
    assert "</style" not in asset("page.css") and "</script" not in asset("page.js")
    page = render_page(_tiny_pick_data(), participant='A <b>"x"</b>')
    assert asset("page.css") in page and asset("page.js") in page
    assert "0 of 2 chosen" in page and "of the 3 candidate sites" in page
    assert 'value="A &lt;b&gt;&quot;x&quot;&lt;/b&gt;"' in page
    assert "$" not in page.replace(asset("page.js"), "")  # every placeholder filled
    with pytest.raises(ValueError, match="page.html"):
        asset("../pyproject.toml")


def test_built_wheel_carries_the_page_files_and_renders_from_them(tmp_path):
    """A regular (non-editable) install: build the wheel from a copy of the project, unpack
    it outside the repository and render the page there."""
    import hashlib
    import sys
    import zipfile

    from softsense.viz.pick.page import ASSETS, render_page

    root = Path(__file__).resolve().parents[1]
    proj = tmp_path / "proj"
    proj.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(root / name, proj / name)
    shutil.copytree(
        root / "src", proj / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info")
    )
    build = "import sys; from setuptools import build_meta; build_meta.build_wheel(sys.argv[1])"
    subprocess.run(
        [sys.executable, "-c", build, str(tmp_path / "dist")],
        cwd=proj,
        check=True,
        capture_output=True,
    )
    (wheel,) = (tmp_path / "dist").glob("softsense-*.whl")
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        assert {f"softsense/viz/pick/{n}" for n in ASSETS} <= set(z.namelist())
        z.extractall(site)
    script = (
        "import hashlib, sys; sys.path.insert(0, 'tests'); import numpy as np\n"
        "import softsense.viz.pick as pick\n"
        "from test_pick import _tiny_pick_data\n"
        "print(pick.__file__)\n"
        "print(hashlib.sha256(pick.render_page(_tiny_pick_data()).encode()).hexdigest())\n"
    )
    (tmp_path / "tests").mkdir()
    shutil.copy(Path(__file__), tmp_path / "tests" / "test_pick.py")
    env = {**os.environ, "PYTHONPATH": str(site)}
    got = subprocess.run(
        [sys.executable, "-c", script],
        cwd=tmp_path,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    assert Path(got[-2]).is_relative_to(site)  # the unpacked wheel, not the repository
    assert got[-1] == hashlib.sha256(render_page(_tiny_pick_data()).encode()).hexdigest()
