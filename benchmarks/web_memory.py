"""Server memory over many jobs' rendering windows, and the idle CPU of a finished job's page.

1. Memory: one finished job's folder (from ``--data``, or a job of ``--frames`` frames run here
   first) is copied into ``--jobs`` job records of a new data folder (``JobStore.add``, then
   marked done) before ``mosculp serve`` starts on it. Each job's rendering window is then
   viewed in turn, as the page does (``GET /style``, ``POST /preview``), and the server
   process's resident memory (``VmRSS`` in ``/proc``) is printed after each; the bar: flat
   within 100 MB after the first job.
2. Idle CPU: headless Chromium (Debian's ``chromium``, through Playwright) opens a finished
   job's page, waits until its 3D view and preview are drawn, then sits ``--idle-s`` seconds;
   the CPU time of all the browser's processes over that time, as a share of one core, is
   printed (the bar: under 5 %). ``--viewer-js FILE`` serves another ``viewer.js`` in its place
   and measures that too (the one before issue 26 drew every animation frame).

    python benchmarks/web_memory.py --data /tmp/costs            # a data folder with a finished job
    python benchmarks/web_memory.py --frames 12                  # run a job first (minutes)
    python benchmarks/web_memory.py --data D --viewer-js old_viewer.js
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import requests

from mosculp.testing.data import DANCE_CLIP

MB = 2 ** 20


def rss_bytes(pid: int) -> int:
    """Resident memory of process ``pid``, bytes (``VmRSS`` of ``/proc/PID/status``)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def finished_job(data: Path):
    """The newest done job of the data folder ``data`` -> (JobStore, Job), or None."""
    from mosculp.web.jobs import JobStore
    store = JobStore(data)
    done = [j for j in store.all() if j.status == "done"]
    return (store, done[-1]) if done else None


def run_one_job(data: Path, frames: int, render_size: int) -> None:
    """A job of ``frames`` frames of the dance clip, run to the end by a server on ``data``."""
    from mosculp.web.process import ServerProcess
    with ServerProcess(data, "--render-size", str(render_size)) as server, open(DANCE_CLIP, "rb") as f:
        job = requests.post(f"{server.url}/api/jobs", params={"name": DANCE_CLIP.name, "end": frames}, data=f,
                            timeout=120).json()["id"]
        while (j := requests.get(f"{server.url}/api/jobs/{job}", timeout=30).json())["status"] not in ("done", "failed"):
            time.sleep(2)
        if j["status"] == "failed":
            raise SystemExit(f"the job failed: {j['error']}")


def copies(src_data: Path, dst_data: Path, n: int) -> list[str]:
    """``n`` done jobs in ``dst_data``, each a copy of ``src_data``'s newest finished job's folder."""
    from mosculp.web.jobs import JobStore
    store, job = finished_job(src_data)
    src = store.folder(job.id)
    dst = JobStore(dst_data)
    ids = []
    for i in range(n):
        jid = dst.new_id()
        shutil.copytree(src, dst.folder(jid), ignore=shutil.ignore_patterns("frames", "previous"))
        dst.add(jid, f"copy {i + 1} of {job.name}", job.input, job.options)
        dst.update(jid, status="done", stages=job.stages)
        ids.append(jid)
    return ids


def memory_over_jobs(url: str, pid: int, ids: list[str]) -> list[int]:
    """View each job's rendering window in turn -> the server's RSS after each, bytes."""
    out = []
    for i, jid in enumerate(ids):
        style = requests.get(f"{url}/api/jobs/{jid}/style", timeout=60).json()["style"]
        r = requests.post(f"{url}/api/jobs/{jid}/preview", json=style, timeout=600)
        r.raise_for_status()
        out.append(rss_bytes(pid))
        print(f"  after job {i + 1:2d}: server RSS {out[-1] / MB:7.1f} MB (preview {r.headers['X-Preview-Seconds']} s)",
              flush=True)
    return out


def tree(root_pids: set[int]) -> set[int]:
    """``root_pids`` and all their descendants now (from ``/proc/*/stat``)."""
    parent = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    out, grew = set(root_pids), True
    while grew:
        new = {p for p, pp in parent.items() if pp in out} - out
        out |= new
        grew = bool(new)
    return out


def cpu_seconds(pids: set[int]) -> dict[int, float]:
    """User + system CPU time so far of each of ``pids`` still running, s."""
    tick, out = os.sysconf("SC_CLK_TCK"), {}
    for p in pids:
        try:
            f = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            out[p] = (int(f[11]) + int(f[12])) / tick
        except (OSError, IndexError):
            pass
    return out


def browser_pids() -> set[int]:
    """This process's descendants that are Chromium's (Playwright's driver starts it)."""
    out = set()
    for p in tree({os.getpid()}) - {os.getpid()}:
        try:
            if b"chrom" in Path(f"/proc/{p}/cmdline").read_bytes():
                out.add(p)
        except OSError:
            pass
    return out


def idle_cpu(url: str, job: str, idle_s: float, viewer_js: Path | None = None) -> tuple[float, int]:
    """Headless Chromium on ``job``'s page, idle for ``idle_s`` s once drawn -> (share of one core
    its processes used, 3D draws in that time: -1 for a viewer.js that does not count them)."""
    from playwright.sync_api import sync_playwright
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=[
            "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        pg = browser.new_page(viewport={"width": 1500, "height": 1300})
        if viewer_js is not None:
            pg.route("**/static/viewer.js", lambda route: route.fulfill(
                body=viewer_js.read_text(), content_type="text/javascript"))
        pg.goto(f"{url}/")
        pg.select_option("#jobs", job)
        pg.wait_for_selector("#three[data-state=ready]", state="attached", timeout=0)
        pg.wait_for_function("document.querySelector('#preview').dataset.state === 'ready'"
                             " && Number(document.querySelector('#preview').dataset.version || 0) > 0", timeout=0)
        pg.wait_for_timeout(2000)                         # the last draws and decodes settle
        pids = browser_pids()
        draws0 = pg.evaluate("window.mosculp.viewer.renders ?? -1")
        c0, t0 = cpu_seconds(pids), time.monotonic()
        time.sleep(idle_s)
        c1, t1 = cpu_seconds(pids), time.monotonic()
        draws = pg.evaluate("window.mosculp.viewer.renders ?? -1")
        browser.close()
    used = sum(c1[p] - c0[p] for p in c0.keys() & c1.keys())       # the browser's processes, both ends
    return used / (t1 - t0), (draws - draws0 if draws0 >= 0 else -1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", help="a data folder with a finished job (default: run one of --frames frames)")
    ap.add_argument("--frames", type=int, default=12, help="frames of the job run when --data is not given")
    ap.add_argument("--jobs", type=int, default=20, help="job copies whose windows are viewed (default 20)")
    ap.add_argument("--render-size", type=int, default=640, help="the server's --render-size (default 640)")
    ap.add_argument("--idle-s", type=float, default=20.0, help="seconds the page sits idle (default 20)")
    ap.add_argument("--viewer-js", type=Path, help="also measure the idle page with this viewer.js in place")
    ap.add_argument("--skip-memory", action="store_true", help="only the idle CPU")
    args = ap.parse_args()
    os.environ.setdefault("ANNY_CACHE_DIR", str(Path.home() / ".cache" / "mosculp" / "anny"))
    from mosculp.web.process import ServerProcess
    src = Path(args.data) if args.data else Path(tempfile.mkdtemp(prefix="mosculp-webmem-src-"))
    if finished_job(src) is None:
        print(f"no finished job in {src}: running {args.frames} frames of {DANCE_CLIP.name} (minutes) ...", flush=True)
        run_one_job(src, args.frames, args.render_size)
    data = Path(tempfile.mkdtemp(prefix="mosculp-webmem-"))
    ids = copies(src, data, 1 if args.skip_memory else args.jobs)
    print(f"{len(ids)} copies of a finished job in {data}", flush=True)
    with ServerProcess(data, "--render-size", str(args.render_size)) as server:
        if not args.skip_memory:
            print(f"server RSS at start: {rss_bytes(server.proc.pid) / MB:.1f} MB; viewing {len(ids)} rendering windows:")
            rss = memory_over_jobs(server.url, server.proc.pid, ids)
            marks = [n for n in (1, 5, 20, len(rss)) if n <= len(rss)]
            growth = max(rss[1:], default=rss[0]) - rss[0]
            held = max(rss[2:], default=rss[-1]) - rss[min(1, len(rss) - 1)]
            print("server RSS after " + ", ".join(f"{n} jobs {rss[n - 1] / MB:.0f} MB" for n in dict.fromkeys(marks))
                  + f"; growth after the first: {growth / MB:+.0f} MB (max), {(rss[-1] - rss[0]) / MB:+.0f} MB (last); "
                  f"bar: within 100 MB: {'met' if growth <= 100 * MB else 'NOT met'}; after the second (the "
                  f"previews keep 2 jobs' renderers): {held / MB:+.0f} MB (max)")
        for name, js in (("this viewer.js", None), (str(args.viewer_js), args.viewer_js)):
            if name == "None":
                continue
            share, draws = idle_cpu(server.url, ids[0], args.idle_s, js)
            print(f"idle finished job's page ({name}): {100 * share:.1f} % of a core over {args.idle_s:.0f} s, "
                  f"{draws} 3D draws; bar under 5 %: {'met' if share < 0.05 else 'NOT met'}", flush=True)
    shutil.rmtree(data, ignore_errors=True)


if __name__ == "__main__":
    main()
