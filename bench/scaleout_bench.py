#!/usr/bin/env python3
"""Scale-out figures (issue 12) with the real engine (build/server/quadcloud-server), outside CI.

  scaleout_bench.py [--bin build/server/quadcloud-server] [--jobs 40] [--points 3000] [--rounds 3]

  throughput  40 small jobs (spheres of --points points, target_faces 300) submitted at once to:
                embedded   one process, --workers 1 (and --workers 2), --threads-per-job 1
                redis-1w   redis-server + 1 API replica + 1 worker process (--workers 1, 1 thread)
                redis-2w   redis-server + 1 API replica + 2 worker processes
              jobs/min (first created -> last finished) and p50/p95 job latency (created ->
              finished, from the records), modes interleaved round after round; medians printed.
  takeover    a worker SIGKILLed in the middle of a long job (--lease 2): time from the kill to the
              other worker's take-over (its takeovers_total), --rounds times.
  round trips redis_round_trips_total of every process over the redis-2w run, minus the idle rate
              (health checks, blocked takes) measured on the same processes before it, per job.
The machine is shared: say how loaded it was (the script prints the load average) and compare ratios.
"""
import argparse
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests", "integration"))
import scaleout_test as st  # noqa: E402  (Redis, Server, sphere_ply, poll)


class Embedded(st.Server):
    def __init__(self, binary, workdir, workers):
        import http.client  # noqa: F401
        self.name, self.role = "embedded", "all"
        self.log_path = os.path.join(workdir, "embedded.log")
        args = [binary, "--listen", "127.0.0.1:0", "--data-dir", os.path.join(workdir, "data"), "--workers",
                str(workers), "--threads-per-job", "1", "--queue-length", "1000", "--max-wait", "60"]
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=open(self.log_path, "ab"))
        line = self.proc.stdout.readline().decode()
        hostport = line.strip().split("http://", 1)[1]
        self.host, port = hostport.rsplit(":", 1)
        self.port = int(port)


def pct(values, q):
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q * (len(v) - 1))))]


def run_jobs(api, bodies):
    ids = []
    for b in bodies:
        status, _, rec = api.json("POST", "/v1/jobs?target_faces=300", b, {"Content-Type": "application/octet-stream"})
        assert status == 202, (status, rec)
        ids.append(rec["id"])
    records = []
    for job_id in ids:
        def ended():
            status, _, rec = api.json("GET", "/v1/jobs/%s?wait=30" % job_id)
            return rec if status == 200 and rec["state"] in ("succeeded", "failed", "cancelled") else None
        rec = st.poll(ended, 900, "job end")
        assert rec["state"] == "succeeded", rec
        records.append(rec)
    ms = lambda t: st_time(t)
    created = [ms(r["created_at"]) for r in records]
    finished = [ms(r["finished_at"]) for r in records]
    latency = [(f - c) / 1000 for c, f in zip(created, finished)]
    span = (max(finished) - min(created)) / 1000
    return {"jobs_per_min": len(records) / span * 60, "p50_s": pct(latency, 0.5), "p95_s": pct(latency, 0.95), "span_s": span}


def st_time(text):
    # RFC 3339 with milliseconds, UTC ("2026-12-17T10:00:00.123Z")
    from datetime import datetime, timezone
    return datetime.strptime(text, "%Y-%m-%dT%H:%M:%S.%fZ").replace(tzinfo=timezone.utc).timestamp() * 1000


def cluster(binary, workers, lease=30, env=None):
    workdir = tempfile.mkdtemp(prefix="qc-scalebench-")
    redis = st.Redis(workdir)
    redis.start()
    store = os.path.join(workdir, "store")
    mk = lambda name, role, extra=(): st.Server(binary, workdir, name, role, redis.url, store,
                                                ["--lease", str(lease), "--queue-length", "1000"] + list(extra), env)
    api = mk("api", "api")
    ws = [mk("worker-%d" % i, "worker") for i in range(workers)]
    return workdir, redis, api, ws


def close(workdir, redis, procs):
    for p in procs:
        if p.alive():
            p.kill(signal.SIGKILL)
    redis.stop(signal.SIGKILL)
    shutil.rmtree(workdir, ignore_errors=True)


def round_trips(procs):
    return sum(p.metric("redis_round_trips_total") or 0 for p in procs if p.alive())


def throughput(args, bodies):
    results = {}
    for r in range(args.rounds):
        for mode in ("embedded-1", "redis-1w", "embedded-2", "redis-2w"):
            print("round %d %s, load %s" % (r + 1, mode, os.getloadavg()), flush=True)
            if mode.startswith("embedded"):
                workdir = tempfile.mkdtemp(prefix="qc-scalebench-")
                s = Embedded(args.bin, workdir, int(mode[-1]))
                try:
                    res = run_jobs(s, bodies)
                finally:
                    s.kill(signal.SIGKILL)
                    shutil.rmtree(workdir, ignore_errors=True)
            else:
                workdir, redis, api, ws = cluster(args.bin, int(mode[-2]))
                procs = [api] + ws
                idle0 = round_trips(procs)
                t0 = time.monotonic()
                time.sleep(3)  # the idle rate: health checks and blocked takes, no job
                idle_rate = (round_trips(procs) - idle0) / (time.monotonic() - t0)
                before, t1 = round_trips(procs), time.monotonic()
                try:
                    res = run_jobs(api, bodies)
                    total = round_trips(procs) - before
                    res["round_trips_per_job"] = total / len(bodies)
                    res["round_trips_per_job_net"] = (total - idle_rate * (time.monotonic() - t1)) / len(bodies)
                finally:
                    close(workdir, redis, procs)
            print("  ", json.dumps(res), flush=True)
            results.setdefault(mode, []).append(res)
    print("\nmedians over %d rounds (%d jobs of %d points each):" % (args.rounds, len(bodies), args.points))
    print("| mode | jobs/min | p50 s | p95 s | Redis round trips/job (net of idle) |")
    print("|---|---|---|---|---|")
    for mode, rs in results.items():
        med = lambda k: statistics.median(x[k] for x in rs) if k in rs[0] else float("nan")
        print("| %s | %.1f | %.2f | %.2f | %s |" % (mode, med("jobs_per_min"), med("p50_s"), med("p95_s"),
              "%.0f (%.0f)" % (med("round_trips_per_job"), med("round_trips_per_job_net")) if "round_trips_per_job" in rs[0] else "-"))


def takeover(args):
    times = []
    body = st.sphere_ply(args.points * 10, 4242)
    for r in range(args.rounds):
        workdir, redis, api, ws = cluster(args.bin, 2, lease=2)
        try:
            status, _, rec = api.json("POST", "/v1/jobs?target_faces=3000", body, {"Content-Type": "application/octet-stream"})
            job_id = rec["id"]
            victim = st.poll(lambda: next((w for w in ws if any('"job started"' in l and job_id in l
                                                                 for l in w.log().splitlines())), None), 60, "start")
            time.sleep(0.5)
            survivor = [w for w in ws if w is not victim][0]
            t0 = time.monotonic()
            victim.kill(signal.SIGKILL)
            st.poll(lambda: (survivor.metric("takeovers_total") or 0) >= 1, 60, "take-over", interval=0.01)
            times.append(time.monotonic() - t0)
            print("take-over %.2f s after SIGKILL (lease 2 s), load %s" % (times[-1], os.getloadavg()), flush=True)
        finally:
            close(workdir, redis, [api] + ws)
    print("take-over after SIGKILL, lease 2 s: median %.2f s (%s)" % (statistics.median(times), ", ".join("%.2f" % t for t in times)))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default=os.path.join(HERE, "..", "build", "server", "quadcloud-server"))
    ap.add_argument("--jobs", type=int, default=40)
    ap.add_argument("--points", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--only", choices=["throughput", "takeover"], default=None)
    args = ap.parse_args()
    bodies = [st.sphere_ply(args.points, seed) for seed in range(args.jobs)]
    print("load average at start:", os.getloadavg(), flush=True)
    if args.only in (None, "throughput"):
        throughput(args, bodies)
    if args.only in (None, "takeover"):
        takeover(args)
    print("load average at end:", os.getloadavg())


if __name__ == "__main__":
    main()
