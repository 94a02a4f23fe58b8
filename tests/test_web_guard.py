"""The app's guard (issue 26, rows 3, 4 and 7-12 of its table): trusted hosts, no cross-origin
writes, typed and bounded bodies, stalled uploads cut, security headers, no CDN docs pages.

Against the real server process (``mosculp serve`` on a free loopback port) over a data folder
holding one recorded job that has no video (its run fails at once; the routes still know it).
"""
from __future__ import annotations

import json
import socket
import time

import pytest

pytest.importorskip("fastapi")
requests = pytest.importorskip("requests")

from mosculp.web.guard import JSON_DEPTH, Refusal, check_json, json_depth  # noqa: E402
from mosculp.web.jobs import JobStore  # noqa: E402
from mosculp.web.process import ServerProcess  # noqa: E402


class Client:
    """``requests`` against one server, with paths; ``content=`` raw bytes, ``json=`` an object."""

    def __init__(self, server: ServerProcess):
        self.url, self.session = server.url, requests.Session()
        self.cookies = self.session.cookies

    def get(self, path, **kw):
        return self.session.get(self.url + path, timeout=60, **kw)

    def post(self, path, content=None, **kw):
        if content is not None:
            kw["data"] = content
        return self.session.post(self.url + path, timeout=60, **kw)


def record_job(data) -> str:
    """One job in ``data``'s store (a folder, no video) -> its id."""
    store = JobStore(data)
    jid = store.new_id()
    store.folder(jid).mkdir(parents=True)
    store.add(jid, "clip.mp4", "input.mp4", {"start": 0, "end": None, "frames": 30, "width": 640, "height": 360,
                                             "fps": 30.0})
    return jid


@pytest.fixture(scope="module")
def app_and_job(tmp_path_factory):
    """A server over a data folder with one recorded job: (client, job id)."""
    data = tmp_path_factory.mktemp("guard-data")
    jid = record_job(data)
    server = ServerProcess(data)
    try:
        yield Client(server), jid
    finally:
        server.stop()


def test_only_trusted_hosts_are_served(app_and_job):
    c, _ = app_and_job
    assert c.get("/api/jobs").status_code == 200
    assert c.get("/api/jobs", headers={"Host": "localhost:8000"}).status_code == 200
    r = c.get("/api/jobs", headers={"Host": "attacker.example"})
    assert r.status_code == 421 and "attacker.example" in r.json()["error"]
    assert "jobs" not in r.json()


def test_allowed_host_is_served(tmp_path):
    with ServerProcess(tmp_path, "--allow-host", "studio.local") as server:
        c = Client(server)
        assert c.get("/api/jobs", headers={"Host": "studio.local:80"}).status_code == 200
        assert c.get("/api/jobs", headers={"Host": "other.local"}).status_code == 421


def test_cross_origin_writes_are_refused(app_and_job):
    c, jid = app_and_job
    evil = {"Origin": "http://attacker.example", "Content-Type": "text/plain"}
    n0 = len(c.get("/api/jobs").json()["jobs"])
    assert c.post("/api/jobs", content=b"x" * 100, headers=evil).status_code == 403
    assert c.post(f"/api/jobs/{jid}/corrections", content=b'{"frame": 1}', headers=evil).status_code == 403
    assert c.post("/api/jobs", content=b"x", headers={"Sec-Fetch-Site": "cross-site",
                                                     "Content-Type": "video/mp4"}).status_code == 403
    # text/plain from this origin (or none) is refused too: a page elsewhere can send it unasked
    r = c.post(f"/api/jobs/{jid}/corrections", content=b'{"frame": 1}', headers={"Content-Type": "text/plain"})
    assert r.status_code == 415 and "application/json" in r.json()["error"]
    assert c.post("/api/jobs", content=b"x", headers={"Content-Type": "text/plain"}).status_code == 415
    assert len(c.get("/api/jobs").json()["jobs"]) == n0
    # the page's own requests pass the guard (a correction on a job without keypoints: 409)
    own = {"Origin": "http://127.0.0.1:8000", "Sec-Fetch-Site": "same-origin"}
    assert c.post(f"/api/jobs/{jid}/corrections", json={"frame": 1}, headers=own).status_code == 409


@pytest.mark.parametrize("body", [b'{"frame": Infinity}', b'{"frame": NaN}', b'{"frame": 1e400}',
                                  b'{"keyframes": 1e400}', b"[" * 100_000 + b"]" * 100_000, b'{"frame": 1',
                                  b"\xff\xfe"])
def test_malformed_json_is_a_400_never_a_500(app_and_job, body):
    c, jid = app_and_job
    for route in ("corrections", "preview"):
        r = c.post(f"/api/jobs/{jid}/{route}", content=body, headers={"Content-Type": "application/json"})
        assert r.status_code == 400, (route, body[:20], r.text)
        assert "\n" not in r.json()["error"]


def test_json_bodies_are_capped(app_and_job):
    c, jid = app_and_job
    big = json.dumps({"frame": 1, "pad": "x" * (2 * 2 ** 20)}).encode()
    r = c.post(f"/api/jobs/{jid}/corrections", content=big, headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and "1 MB" in r.json()["error"]


@pytest.mark.parametrize("body", [{"frame": 1, "foo": 1}, {"frame": "1"}, {"frame": 1, "all_correct": "yes"},
                                  {"frame": 1, "joint": 3, "x": "10", "y": 5}])
def test_wrong_correction_fields_are_refused(app_and_job, body):
    c, jid = app_and_job
    r = c.post(f"/api/jobs/{jid}/corrections", json=body)
    assert r.status_code == 400, (body, r.text)


def test_one_frame_span_is_refused(app_and_job):
    c, _ = app_and_job
    r = c.post("/api/jobs?start=0&end=1", content=b"x" * 10, headers={"Content-Type": "video/mp4"})
    assert r.status_code == 400 and "at least 2 frames" in r.json()["error"]


def test_headers_and_no_cdn_docs(app_and_job):
    c, _ = app_and_job
    for path in ("/api/jobs", "/", "/api/jobs/nope"):
        h = c.get(path).headers
        assert h["x-content-type-options"] == "nosniff", path
        assert "frame-ancestors 'none'" in h["content-security-policy"], path
    assert c.get("/docs").status_code == 404 and c.get("/redoc").status_code == 404
    assert "cdn" not in c.get("/api/openapi.json").text.lower()


def test_token_is_required_when_set(tmp_path):
    with ServerProcess(tmp_path, "--token", "s3cret-token") as server:
        check_token_rules(Client(server))


def check_token_rules(c: Client) -> None:
    assert c.get("/api/jobs").status_code == 401
    r = c.get("/?token=s3cret-token")
    assert r.status_code == 200 and "mosculp_token" in r.headers["set-cookie"]
    assert c.get("/api/jobs").status_code == 200                    # the cookie now
    c.cookies.clear()
    assert c.get("/api/jobs").status_code == 401
    assert c.get("/api/jobs", headers={"Authorization": "Bearer s3cret-token"}).status_code == 200
    assert c.get("/api/jobs", headers={"Authorization": "Bearer wrong"}).status_code == 401


def test_json_checks_reference():
    """The non-recursive depth count agrees with a brute-force recursive one."""
    def depth(x):
        return 1 + max((depth(v) for v in (x.values() if isinstance(x, dict) else x)), default=0) \
            if isinstance(x, (dict, list)) else 0
    for obj in ([], {"a": [1, {"b": "[[[{"}]}, [[[]]], {"s": "\\\"[", "t": [[1], [2, [3]]]}, 7, "x"):
        assert json_depth(json.dumps(obj).encode()) == depth(obj)
    check_json(json.dumps([[0]] * 3).encode())
    with pytest.raises(Refusal):
        check_json(("[" * (JSON_DEPTH + 1) + "]" * (JSON_DEPTH + 1)).encode())


@pytest.mark.slow
def test_stalled_upload_is_cut_and_leaves_nothing(tmp_path):
    """Half a body, then silence: after the body timeout the server drops the upload
    (its ``upload.part`` and job folder go) and keeps answering."""
    from mosculp.web.process import ServerProcess
    server = ServerProcess(tmp_path, "--body-timeout", "2")
    try:
        host, port = server.url.split("//")[1].split(":")
        s = socket.create_connection((host, int(port)))
        s.sendall(b"POST /api/jobs?name=a.mp4 HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: video/mp4\r\n"
                  b"Content-Length: 100000\r\n\r\n" + b"\0" * 50_000)
        time.sleep(1.0)
        assert list(tmp_path.glob("jobs/*/upload.part")), "the upload should be in progress"
        deadline = time.time() + 20
        while list(tmp_path.glob("jobs/*/upload.part")) and time.time() < deadline:
            time.sleep(0.5)
        assert not list(tmp_path.glob("jobs/*/upload.part"))
        s.close()
        assert requests.get(server.url + "/api/jobs", timeout=10).json()["jobs"] == []
    finally:
        server.stop()


def test_style_flags_and_numbers_are_strict():
    """``{"specular": "no"}`` was read as on; non-finite numbers were 500s."""
    from mosculp.config import Style
    from mosculp.errors import MosculpError
    for bad in ({"specular": "no"}, {"shadows": 1}, {"transparency": float("inf")}, {"keyframes": 1e400},
                {"span": [0, float("inf")]}):
        with pytest.raises(MosculpError):
            Style.parse(bad, ["torso"], (0, 10))
    assert Style.parse({"specular": False}, ["torso"], (0, 10)).specular is False


def test_multipart_upload_is_accepted(app_and_job, tmp_path):
    """``curl -F video=@clip.mp4`` (and an HTML form): the file part is the video, stored whole."""
    from mosculp.testing.clips import level_frames, write_clip
    c, _ = app_and_job
    clip = write_clip(tmp_path / "tiny.mp4", level_frames(6, 64, 48))
    r = c.post("/api/jobs?name=tiny.mp4", files={"video": ("tiny.mp4", clip.read_bytes(), "video/mp4")},
               data={"note": "ignored"})
    assert r.status_code == 201, r.text
    job = r.json()
    assert job["options"]["frames"] == 6 and job["name"] == "tiny.mp4"
    r = c.post("/api/jobs", files={"note": (None, "no file here")})
    assert r.status_code == 400 and "no video file" in r.json()["error"]


def test_an_upload_gives_the_persons_height_to_the_fit(app_and_job, tmp_path):
    """``height_cm`` (the form's "person's height"): kept in the job and handed to the fit as
    ``height_m``; out of 50-250 cm it is refused with one line and no job."""
    from mosculp.testing.clips import level_frames, write_clip
    from mosculp.web.config import ServeConfig
    from mosculp.web.jobs import Job, job_config
    c, _ = app_and_job
    clip = write_clip(tmp_path / "tall.mp4", level_frames(6, 64, 48)).read_bytes()
    r = c.post("/api/jobs?name=tall.mp4&height_cm=185", content=clip, headers={"Content-Type": "video/mp4"})
    assert r.status_code == 201, r.text
    opts = r.json()["options"]
    assert opts["person_height_cm"] == 185
    job = Job(**{**{f: None for f in Job.__dataclass_fields__}, "options": opts})
    assert job_config(job, ServeConfig()).fit.height_m == pytest.approx(1.85)
    assert job_config(Job(**{**job.__dict__, "options": {**opts, "person_height_cm": None}}),
                      ServeConfig()).fit.height_m is None
    before = len(c.get("/api/jobs").json()["jobs"])
    r = c.post("/api/jobs?name=tall.mp4&height_cm=400", content=clip, headers={"Content-Type": "video/mp4"})
    assert r.status_code == 400 and "50-250 cm" in r.json()["error"] and "\n" not in r.json()["error"]
    assert len(c.get("/api/jobs").json()["jobs"]) == before
