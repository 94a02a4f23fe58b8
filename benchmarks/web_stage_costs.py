"""Seconds each stage of a web job takes on this machine, per frame and fixed, for the page's
estimate (:mod:`mosculp.web.estimate`).

Uploads spans of ``--spans`` frames of the dance clip (1920x1080) to one ``mosculp serve``, one
job after another, and records when the API first shows each stage running and done (polled
every 0.25 s); then fits ``seconds = fixed + per_frame * frames`` to each stage over the spans
and prints the table :data:`mosculp.web.estimate.MEASURED` holds. Each job's figures (and the
load average while it ran: the machine may be shared) are kept in ``DATA/stage_costs.json``
and a later run on the same folder fits over them too. The data folder is kept (its jobs serve
``benchmarks/web_memory.py``).

    python benchmarks/web_stage_costs.py --data /tmp/costs --spans 12 36 --render-size 640
    python benchmarks/web_stage_costs.py --data /tmp/costs --spans 4      # one more span, fit over all
    python benchmarks/web_stage_costs.py --data X --workdirs WORK...      # a finished run's records
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import requests

from mosculp.testing.data import DANCE_CLIP
from mosculp.workdir import STAGES


def stage_seconds(url: str, frames: int, poll_s: float = 0.25) -> dict[str, float]:
    """Run ``frames`` frames of the clip as a job -> stage -> seconds from running to done."""
    with open(DANCE_CLIP, "rb") as f:
        job = requests.post(f"{url}/api/jobs", params={"name": DANCE_CLIP.name, "end": frames}, data=f,
                            timeout=120).json()["id"]
    began, ended = {}, {}
    while True:
        j = requests.get(f"{url}/api/jobs/{job}", timeout=30).json()
        now = time.monotonic()
        for s in STAGES:
            st = j["stages"][s]["state"]
            if st in ("running", "done") and s not in began:
                began[s] = now
            if st == "done" and s not in ended:
                ended[s] = now
            if s == "track" and j["stages"][s]["phase"] == "hmm" and "hmm" not in began:
                began["hmm"] = now
        if "hmm" in began and "track" in ended:
            ended["hmm"] = ended["track"]
        if j["status"] == "failed":
            raise SystemExit(f"the {frames}-frame job failed: {j['error']}")
        if j["status"] == "done":
            return {s: ended[s] - began[s] for s in (*STAGES, "hmm") if s in ended}
        time.sleep(poll_s)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, help="data folder of the server started here (kept)")
    ap.add_argument("--spans", type=int, nargs="*", default=[12, 36], help="frames of each job (default 12 36)")
    ap.add_argument("--render-size", type=int, default=640, help="the server's --render-size (default 640)")
    ap.add_argument("--workdirs", nargs="+", type=Path, help="only print the stage seconds that finished work "
                    "folders' records give (mosculp.web.estimate.observed_seconds), per frame too")
    args = ap.parse_args()
    if args.workdirs:
        from mosculp.web.estimate import observed_seconds
        for w in args.workdirs:
            o = observed_seconds(w)
            print(f"{w}: " + ("no complete stage records" if o is None else f"{o['frames']} frames: " + ", ".join(
                f"{s} {o[s]:.1f} s ({o[s] / o['frames']:.3f} s/frame)" for s in (*STAGES, "hmm"))))
        return
    os.environ.setdefault("ANNY_CACHE_DIR", str(Path.home() / ".cache" / "mosculp" / "anny"))
    from mosculp.web.process import ServerProcess
    record = Path(args.data) / "stage_costs.json"        # rows of earlier runs on this folder count too
    rows = json.loads(record.read_text()) if record.exists() else []
    if args.spans:
        with ServerProcess(Path(args.data), "--render-size", str(args.render_size)) as server:
            for n in args.spans:
                load = os.getloadavg()[0]
                secs = stage_seconds(server.url, n)
                rows.append({"frames": n, "seconds": secs, "load": round((load + os.getloadavg()[0]) / 2, 1),
                             "render_size": args.render_size})
                record.write_text(json.dumps(rows, indent=1))
    for r in rows:
        print(f"{r['frames']:4d} frames (load average {r['load']}): " + ", ".join(f"{s} {v:.1f} s" for s, v in r["seconds"].items())
              + f"; total {sum(r['seconds'][s] for s in STAGES):.1f} s", flush=True)
    n = np.array([r["frames"] for r in rows], float)
    print(f"fit seconds = fixed + per_frame * frames over spans {n.astype(int).tolist()}:")
    for s in (*STAGES, "hmm"):
        if not all(s in r["seconds"] for r in rows):
            continue
        y = np.array([r["seconds"][s] for r in rows])
        per, fixed = np.polyfit(n, y, 1) if len(set(n)) > 1 else (y[0] / n[0], 0.0)
        print(f'    "{s}": ({max(fixed, 0.0):.2f}, {max(per, 0.0):.3f}),')


if __name__ == "__main__":
    main()
