"""The picker's HTTP API and write-back, without a browser."""
import http.client
import json
import os
import queue
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from picker_case import A1, make_case, h1_at, v1_at
from vidrecon.errors import VidreconError
from vidrecon.picker import serve
from vidrecon.picker.session import Pick, write_picks
from vidrecon.video import FrameReader

ROOT = Path(__file__).resolve().parents[1]


class Running:
    """serve() in a thread; .req() talks to it over raw HTTP (paths sent exactly as given)."""

    def __init__(self, case, **kw):
        q = queue.Queue()
        self.result = None

        def run():
            try:
                self.result = serve(case, open_browser=False, on_ready=q.put, out=open(os.devnull, "w"), **kw)
            finally:
                q.put(None)

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()
        self.srv = q.get(timeout=20)
        assert self.srv is not None, "server did not start"
        self.token = self.srv.token

    def req(self, method, path, body=None, token=True, host=None):
        c = http.client.HTTPConnection("127.0.0.1", self.srv.port, timeout=10)
        headers = {"Host": host or f"127.0.0.1:{self.srv.port}"}
        if token:
            headers["X-Vidrecon-Token"] = self.token
        data = None if body is None else json.dumps(body).encode()
        c.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
        for k, v in headers.items():
            c.putheader(k, v)
        if data is not None:
            c.putheader("Content-Type", "application/json")
        c.putheader("Content-Length", str(len(data or b"")))
        c.endheaders(data)
        r = c.getresponse()
        out = r.status, r.getheader("Content-Type"), r.read()
        c.close()
        return out

    def json(self, method, path, body=None):
        st, _, data = self.req(method, path, body)
        return st, json.loads(data)

    def stop(self):
        if self.thread.is_alive():
            self.srv.shutdown()
        self.thread.join(10)


@pytest.fixture
def case(tmp_path):
    return make_case(tmp_path / "case")


def test_pick_undo_finish_writes_case(case):
    original = case.read_bytes()
    run = Running(case)
    try:
        assert run.srv.httpd.server_address[0] == "127.0.0.1"
        st, s = run.json("GET", "/api/state")
        assert st == 200
        assert s["todo"] == ["a1", "h1", "v1"] and s["next"] == "a1"  # a2 already has px
        assert (s["width"], s["height"], s["n_frames"]) == (320, 240, 10)
        # pick without a name places the next point; with a name, that point
        st, s = run.json("POST", "/api/pick", {"px": [A1[0] + 0.25, A1[1]], "frame": 3})
        assert st == 200 and s["next"] == "h1" and s["history"] == ["a1"]
        st, s = run.json("POST", "/api/pick", {"name": "h1", "px": [5, 5], "frame": 5})
        st, s = run.json("POST", "/api/undo")  # Backspace
        assert s["next"] == "h1" and s["history"] == ["a1"]
        run.json("POST", "/api/pick", {"name": "h1", "px": list(h1_at(5)), "frame": 5})
        run.json("POST", "/api/pick", {"name": "v1", "px": list(v1_at(7)), "frame": 7})
        # a nudge re-places the last pick by name
        st, s = run.json("POST", "/api/pick", {"name": "v1", "px": [v1_at(7)[0] + 0.1, v1_at(7)[1]], "frame": 7})
        assert s["history"] == ["a1", "h1", "v1"] and s["next"] is None
        # bad picks are refused with a reason, state unchanged
        for body, msg in [({"name": "a2", "px": [1, 1], "frame": 0}, "not a point to pick"),
                          ({"name": "a1", "px": [320, 1], "frame": 0}, "outside"),
                          ({"name": "a1", "px": [1, 1], "frame": 10}, "frame must be"),
                          ({"name": "a1", "px": ["x", 1], "frame": 0}, "two numbers")]:
            st, e = run.json("POST", "/api/pick", body)
            assert st == 400 and msg in e["error"], (body, e)
        st, res = run.json("POST", "/api/finish")
        assert st == 200 and res["status"] == "saved" and res["missing"] == []
        run.thread.join(10)
        assert not run.thread.is_alive(), "server kept running after finish"
    finally:
        run.stop()
    assert run.result.status == "saved"
    assert case.with_name("case.json.bak").read_bytes() == original
    old, new = json.loads(original), json.loads(case.read_text())
    r = {p["name"]: p for p in new["reference_points"] + new["track"]}
    assert r["a1"]["px"] == [A1[0] + 0.25, A1[1]] and r["a1"]["frame"] == 3
    assert r["h1"]["px"] == list(h1_at(5)) and r["h1"]["frame"] == 5
    assert r["v1"]["px"] == pytest.approx([v1_at(7)[0] + 0.1, v1_at(7)[1]], abs=1e-9) and r["v1"]["frame"] == 7
    # everything else untouched, keys in their order (px right after frame)
    assert list(new) == list(old)
    assert new["reference_points"][1] == old["reference_points"][1]
    assert [list(p) for p in new["track"]] == [["name", "frame", "px", "plane", "body"],
                                               ["name", "plane", "body", "frame", "px", "target"]]
    for o, n in zip(old["reference_points"] + old["track"], new["reference_points"] + new["track"]):
        assert {k: v for k, v in n.items() if k not in ("px", "frame")} == {k: v for k,
                                                                            v in o.items() if k not in ("px", "frame")}
    assert {k: new[k] for k in new if k not in ("reference_points", "track")} == \
           {k: old[k] for k in old if k not in ("reference_points", "track")}
    assert case.read_text() == json.dumps(new, indent=2) + "\n"  # indent 2


def test_token_host_and_path_traversal(case, tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("do not serve")
    (case.parent / "sub").mkdir()
    (case.parent / "sub" / "note.txt").write_text("inside")
    os.symlink(secret, case.parent / "link.txt")
    run = Running(case)
    try:
        tok = run.token
        assert run.req("GET", "/api/state", token=False)[0] == 403
        assert run.req("GET", f"/api/state?token={tok}x", token=False)[0] == 403
        assert run.req("GET", f"/api/state?token={tok}", token=False)[0] == 200
        assert run.req("POST", "/api/abort", token=False)[0] == 403  # other pages cannot end the session
        assert run.req("GET", "/api/state", host=f"evil.example:{run.srv.port}")[0] == 403  # DNS rebinding
        st, ctype, body = run.req("GET", "/case/sub/note.txt")
        assert st == 200 and body == b"inside" and ctype.startswith("text/plain")
        st, _, body = run.req("GET", "/case/case.json")
        assert st == 200 and body == case.read_bytes()
        for bad in ["/case/../secret.txt", "/case/%2e%2e/secret.txt", "/case/sub/../../secret.txt",
                    "/case/..%2fsecret.txt", "/case//etc/passwd", "/case/%2fetc%2fpasswd", "/case/link.txt",
                    "/case/sub/%2e%2e/%2e%2e/secret.txt", "/case/..\\secret.txt"]:
            st, _, body = run.req("GET", bad)
            assert st in (403, 404) and b"do not serve" not in body and b"root:" not in body, bad
        assert run.req("GET", "/case/../secret.txt")[0] == 403
        assert run.req("GET", "/frame/10.png")[0] == 404
        assert run.req("GET", "/nothing")[0] == 404
        st, ctype, page = run.req("GET", "/")
        assert st == 200 and ctype.startswith("text/html") and b"window.picker" in page
        assert b"http://" not in page and b"https://" not in page  # offline: nothing fetched from elsewhere
        # frames are the video's frames, losslessly
        reader = FrameReader(case.parent / "clip.mp4")
        for k in (7, 2, 9):
            st, ctype, png = run.req("GET", f"/frame/{k}.png")
            assert st == 200 and ctype == "image/png"
            im = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
            assert np.array_equal(im, reader.read(k, "bgr24"))
        reader.close()
        st, res = run.json("POST", "/api/abort")
        assert res["status"] == "aborted"
        run.thread.join(10)
    finally:
        run.stop()
    assert run.result.status == "aborted"
    assert not case.with_name("case.json.bak").exists()


def test_abort_writes_nothing(case):
    before = case.read_bytes()
    run = Running(case)
    try:
        run.json("POST", "/api/pick", {"px": [1, 2], "frame": 0})
        assert run.json("POST", "/api/abort")[1]["status"] == "aborted"
        run.thread.join(10)
        assert not run.thread.is_alive()
    finally:
        run.stop()
    assert case.read_bytes() == before
    assert sorted(p.name for p in case.parent.iterdir()) == ["case.json", "clip.mp4"]


def test_only_all_and_nothing_to_pick(case):
    run = Running(case, only=["a2", "h1"])
    try:
        assert run.json("GET", "/api/state")[1]["todo"] == ["a2", "h1"]
        run.json("POST", "/api/pick", {"name": "a2", "px": [200.5, 100.25], "frame": 1})
        run.json("POST", "/api/finish")
        run.thread.join(10)
    finally:
        run.stop()
    assert run.result.saved == [{"name": "a2", "px": [200.5, 100.25], "frame": 1}] and run.result.missing == ["h1"]
    a2 = json.loads(case.read_text())["reference_points"][1]
    assert list(a2) == ["name", "world", "px", "frame", "refine"] and a2["px"] == [200.5, 100.25] and a2["frame"] == 1
    run = Running(case, repick_all=True)
    try:
        assert run.json("GET", "/api/state")[1]["todo"] == ["a1", "a2", "h1", "v1"]
        assert run.json("POST", "/api/finish")[1]["status"] == "nothing"
        run.thread.join(10)
    finally:
        run.stop()
    assert run.result.status == "nothing"
    with pytest.raises(VidreconError, match="no point named zz"):
        serve(case, open_browser=False, only=["zz"])
    raw = json.loads(case.read_text())
    for p in raw["reference_points"] + raw["track"]:
        p.setdefault("px", [1.0, 1.0])
    case.write_text(json.dumps(raw))
    assert serve(case, open_browser=False).status == "nothing_to_pick"


def test_write_picks_refuses_when_point_vanished(case):
    before = case.read_bytes()
    with pytest.raises(VidreconError, match="zz"):
        write_picks(case, [Pick("a1", (1.0, 2.0), 0), Pick("zz", (1.0, 2.0), 0)])
    assert case.read_bytes() == before and not case.with_name("case.json.bak").exists()


def test_write_picks_key_placement(case):
    raw = json.loads(case.read_text())
    raw["reference_points"][0] = {"name": "a1", "world": [0, 0, 0], "refine": True}  # no frame, no px
    raw["reference_points"][1] = {"name": "a2", "px": [3, 4], "world": [1, 0, 0]}  # px, no frame
    case.write_text(json.dumps(raw))
    write_picks(case, [Pick("a1", (1.0000000004, -0.0), 2), Pick("a2", (5.0, 6.0), 1)])
    new = json.loads(case.read_text())["reference_points"]
    assert list(new[0]) == ["name", "world", "frame", "px", "refine"]
    assert new[0]["px"] == [1.0, 0.0] and new[0]["frame"] == 2  # stored to 1e-6 px
    assert list(new[1]) == ["name", "frame", "px", "world"] and new[1]["px"] == [5.0, 6.0]
    assert "-0.0" not in case.read_text()


def test_cli_pick_prints_url_and_saves(case):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([sys.executable, "-m", "vidrecon", "pick", str(case), "--no-browser", "--only", "h1"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    try:
        url = None
        for line in p.stdout:
            if "http://127.0.0.1:" in line:
                url = line.split("open ", 1)[1].strip()
                break
        assert url, p.stderr.read()
        hostport, token = url.split("//")[1].split("/")[0], url.split("token=")[1]
        c = http.client.HTTPConnection(hostport, timeout=10)
        hdr = {"X-Vidrecon-Token": token, "Content-Type": "application/json"}
        c.request("POST", "/api/pick", json.dumps({"px": [150, 180], "frame": 5}), hdr)
        assert c.getresponse().status == 200
        c = http.client.HTTPConnection(hostport, timeout=10)
        c.request("POST", "/api/finish", "{}", hdr)
        assert c.getresponse().status == 200
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert "saved 1 pick(s)" in out and "h1" in out and "(150.000, 180.000)  frame 5" in out
    assert "still without px: " not in out  # --only h1: nothing else was to pick
