#!/usr/bin/env python3
"""Scale-out against real processes (issue 12): a real redis-server (free loopback port, temporary
directory, appendonly yes), two API replicas and two workers of the test server (the real server
program with the box engine, tests/server/test_engine.h) sharing one --store-dir.

  scaleout_test.py SCENARIO TEST_SERVER_BINARY
    round-robin   30 jobs round-robin over both replicas, 6 of them resent with the same
                  Idempotency-Key to the other replica: one job per key, every job succeeded, each
                  result the same bytes from either replica
    worker-kill   a worker SIGKILLed mid-job: the other takes it over within the lease, it
                  succeeds (attempts 2), the event stream watched on the other replica saw it through
    api-kill      an API replica SIGKILLed in the middle of an upload: the retry with the same key
                  on the other replica makes one job, and the half upload is not a job
    redis-restart Redis stopped for a few seconds and restarted on the same AOF: /readyz 503 and
                  uploads 503 + Retry-After meanwhile, every accepted job ends succeeded
    worker-drain  SIGTERM to a worker with a short --grace: its running job is handed back and
                  finishes on the other worker (attempts 1), the drained worker exits 0
    attempts      a job whose workers are SIGKILLed twice ends failed/interrupted (--max-attempts 2)
    retention     --retention 2, --orphan-grace 1: ended jobs answer 410 for their results, then
                  404, their Redis keys (record, events, idempotency key, index) and store files
                  are gone, the key can be used again; an input directory and a spool without a
                  record are deleted; a SIGKILLed idle worker's consumer leaves the group
    readme        the README's sh blocks (curl and the quadcloud client, QUADCLOUD_CLIENT=path)
                  run unchanged against an API replica

Exits 0 when the scenario held, 1 with messages otherwise; skips (exit 77, message) without
redis-server. Waits poll their condition with generous deadlines; no sleep-then-assert.
"""
import http.client
import json
import math
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

failures = []


def check(cond, message):
    if not cond:
        failures.append(message)
        print("FAIL:", message, flush=True)
    return cond


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def poll(condition, deadline_s, what, interval=0.05):
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError("timed out after %.0f s waiting for %s" % (deadline_s, what))


def sphere_ply(n, seed, radius=1.0):
    """An ascii PLY of n points on a sphere (a seed-dependent centre, so jobs differ)."""
    rng = random.Random(seed)
    cx, cy, cz = rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-5, 5)
    lines = ["ply", "format ascii 1.0", "element vertex %d" % n, "property float x", "property float y",
             "property float z", "end_header"]
    golden = math.pi * (3 - math.sqrt(5))
    for i in range(n):
        y = 1 - 2 * (i + 0.5) / n
        r = math.sqrt(1 - y * y)
        t = golden * i
        lines.append("%.6f %.6f %.6f" % (cx + radius * r * math.cos(t), cy + radius * y, cz + radius * r * math.sin(t)))
    return ("\n".join(lines) + "\n").encode()


class Redis:
    def __init__(self, workdir):
        self.dir = os.path.join(workdir, "redis")
        os.makedirs(self.dir, exist_ok=True)
        self.port = free_port()
        self.proc = None

    def start(self):
        log = open(os.path.join(self.dir, "redis.log"), "ab")
        self.proc = subprocess.Popen(
            ["redis-server", "--port", str(self.port), "--bind", "127.0.0.1", "--dir", self.dir, "--appendonly", "yes",
             "--save", "", "--daemonize", "no", "--protected-mode", "no"],
            stdout=log, stderr=subprocess.STDOUT)
        poll(self.ping, 20, "redis-server to answer PING")

    def ping(self):
        try:
            with socket.create_connection(("127.0.0.1", self.port), timeout=1) as s:
                s.sendall(b"PING\r\n")
                return s.recv(64).startswith(b"+PONG")
        except OSError:
            return False

    def stop(self, sig=signal.SIGTERM):
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(sig)
            self.proc.wait(timeout=20)
        self.proc = None

    @property
    def url(self):
        return "redis://127.0.0.1:%d/0" % self.port


class Server:
    def __init__(self, binary, workdir, name, role, redis_url, store, extra=(), env=None):
        self.name, self.role = name, role
        self.log_path = os.path.join(workdir, name + ".log")
        args = [binary, "--listen", "127.0.0.1:0", "--role", role, "--redis", redis_url, "--store-dir", store,
                "--data-dir", os.path.join(workdir, name + "-data"), "--workers", "1", "--threads-per-job", "1",
                "--io-threads", "2", "--heartbeat", "1", "--max-wait", "60"] + list(extra)
        full_env = dict(os.environ)
        full_env.update(env or {})
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=open(self.log_path, "ab"), env=full_env)
        line = self.proc.stdout.readline().decode()
        if "listening on http://" not in line:
            raise AssertionError("%s did not start: %r; log: %s" % (name, line, self.log()))
        hostport = line.strip().split("http://", 1)[1]
        self.host, port = hostport.rsplit(":", 1)
        self.port = int(port)

    def log(self):
        with open(self.log_path, encoding="utf-8", errors="replace") as f:
            return f.read()

    def request(self, method, path, body=None, headers=None, timeout=30):
        c = http.client.HTTPConnection(self.host, self.port, timeout=timeout)
        try:
            c.request(method, path, body=body, headers=headers or {})
            r = c.getresponse()
            return r.status, dict((k.lower(), v) for k, v in r.getheaders()), r.read()
        finally:
            c.close()

    def json(self, method, path, body=None, headers=None, timeout=30):
        status, hdrs, data = self.request(method, path, body, headers, timeout)
        try:
            return status, hdrs, json.loads(data) if data else None
        except ValueError:
            return status, hdrs, data

    def metric(self, name):
        status, _, body = self.request("GET", "/metrics")
        for line in body.decode().splitlines():
            if line.startswith(name + " ") or line.startswith(name + "{"):
                return float(line.rsplit(" ", 1)[1])
        return None

    def alive(self):
        return self.proc.poll() is None

    def kill(self, sig=signal.SIGKILL):
        if self.alive():
            self.proc.send_signal(sig)
        return self.proc.wait(timeout=60)


class Cluster:
    def __init__(self, binary, engine_steps=2, engine_step_ms=10, lease=1.5, grace=(10, 10), worker_extra=(), extra=()):
        self.workdir = tempfile.mkdtemp(prefix="qc-scaleout-")
        self.store = os.path.join(self.workdir, "store")
        self.binary = binary
        self.redis = Redis(self.workdir)
        self.redis.start()
        self.env = {"QUADCLOUD_TEST_ENGINE_STEPS": str(engine_steps), "QUADCLOUD_TEST_ENGINE_STEP_MS": str(engine_step_ms)}
        self.lease = lease
        self.apis, self.workers = [], []
        self.worker_extra = list(worker_extra)
        self.extra = list(extra)
        try:
            for i in range(2):
                self.apis.append(self.server("api-%d" % i, "api"))
            for i in range(2):
                self.workers.append(self.server("worker-%d" % i, "worker", ["--grace", str(grace[i])] + self.worker_extra))
        except BaseException:
            failures.append("the cluster did not start")
            self.close()
            raise

    def server(self, name, role, extra=()):
        return Server(self.binary, self.workdir, name, role, self.redis.url, self.store,
                      ["--lease", str(self.lease)] + self.extra + list(extra), self.env)

    def close(self):
        for s in self.apis + self.workers:
            if s.alive():
                s.kill(signal.SIGKILL)
        self.redis.stop(signal.SIGKILL)
        if failures:
            print("logs kept in", self.workdir)
            for s in self.apis + self.workers:
                print("----", s.name, "\n" + s.log()[-4000:])
        else:
            shutil.rmtree(self.workdir, ignore_errors=True)

    def submit(self, api, body, key=None, query="?target_faces=200"):
        headers = {"Content-Type": "application/octet-stream"}
        if key:
            headers["Idempotency-Key"] = key
        return api.json("POST", "/v1/jobs" + query, body, headers)

    def wait_end(self, api, job_id, deadline_s=60):
        def ended():
            status, _, rec = api.json("GET", "/v1/jobs/%s?wait=5" % job_id)
            if status == 200 and rec["state"] in ("succeeded", "failed", "cancelled"):
                return rec
            return None
        return poll(ended, deadline_s, "job %s to end" % job_id)

    def redis_cli(self, *args):
        out = subprocess.run(["redis-cli", "-p", str(self.redis.port), "--no-raw"] + list(args), capture_output=True,
                             timeout=10, check=True)
        return out.stdout.decode()

    def worker_running(self, job_id):
        """The worker whose log says it started job_id (its latest start)."""
        for w in self.workers:
            if w.alive() and any('"job started"' in l and job_id in l for l in w.log().splitlines()):
                return w
        return None


def scenario_round_robin(c):
    bodies = [sphere_ply(300, seed) for seed in range(24)]
    ids = {}
    dup_keys = {}
    for i in range(30):
        api = c.apis[i % 2]
        if i < 24:
            key = "rr-key-%d" % i
            status, hdrs, rec = c.submit(api, bodies[i], key)
            check(status == 202, "submit %d on %s: %s %s" % (i, api.name, status, rec))
            ids[key] = rec["id"]
        else:
            j = (i - 24) * 4  # resend jobs 0, 4, 8, ... with the same key to the *other* replica
            key = "rr-key-%d" % j
            other = c.apis[(j + 1) % 2]
            status, hdrs, rec = c.submit(other, bodies[j], key)
            check(status in (200, 202), "duplicate %d: %s" % (j, status))
            dup_keys[key] = rec["id"]
    for key, job_id in dup_keys.items():
        check(job_id == ids[key], "the duplicate of %s made job %s, not %s" % (key, job_id, ids[key]))
    # Same key with another body: refused on either replica.
    status, _, _ = c.submit(c.apis[1], bodies[1], "rr-key-0")
    check(status == 422, "a key reused with another body: %s (want 422)" % status)
    for key, job_id in ids.items():
        rec = c.wait_end(c.apis[hash(key) % 2], job_id)
        check(rec["state"] == "succeeded", "job %s ended %s %s" % (job_id, rec["state"], rec.get("error")))
        a = c.apis[0].request("GET", "/v1/jobs/%s/result?format=ply" % job_id)
        b = c.apis[1].request("GET", "/v1/jobs/%s/result?format=ply" % job_id)
        check(a[0] == 200 and b[0] == 200 and a[2] == b[2] and len(a[2]) > 0,
              "result of %s: %s/%s, %d/%d bytes, same=%s" % (job_id, a[0], b[0], len(a[2]), len(b[2]), a[2] == b[2]))
        o = c.apis[1].request("GET", "/v1/jobs/%s/result?format=obj" % job_id)
        check(o[0] == 200 and len(o[2]) > 0, "obj conversion of %s: %s" % (job_id, o[0]))
    status, _, listing = c.apis[1].json("GET", "/v1/jobs?limit=1000")
    check(status == 200 and len(listing["jobs"]) == 24, "GET /v1/jobs lists %d jobs (want 24)" % len(listing["jobs"]))
    # Workers serve only health and metrics; every replica reports its role and the queue.
    check(c.workers[0].request("GET", "/v1/jobs")[0] == 404, "a worker serves /v1/jobs")
    check(c.workers[0].request("GET", "/readyz")[0] == 200, "worker /readyz")
    check(c.apis[0].metric('server_role{role="api"}') == 1, "api role metric")
    check(c.workers[1].metric('server_role{role="worker"}') == 1, "worker role metric")
    check(poll(lambda: c.apis[0].metric("queue_stream_length") == 0, 10, "stream empty"), "stream length 0 at the end")
    check(c.apis[0].metric("queue_pending") == 0, "pending 0 at the end")
    done = sum(w.metric('jobs_total{state="succeeded"}') or 0 for w in c.workers)
    check(done == 24, "the workers report %d succeeded jobs (want 24: no job ran twice)" % done)


class EventWatcher(threading.Thread):
    def __init__(self, api, job_id):
        super().__init__(daemon=True)
        self.api, self.job_id, self.lines, self.error = api, job_id, [], None
        self.start()

    def run(self):
        try:
            conn = http.client.HTTPConnection(self.api.host, self.api.port, timeout=60)
            conn.request("GET", "/v1/jobs/%s/events" % self.job_id, headers={"Accept": "application/x-ndjson"})
            r = conn.getresponse()
            while True:
                line = r.fp.readline()
                if not line:
                    break
                line = line.strip()
                if line.startswith(b"{"):
                    self.lines.append(json.loads(line))
                if self.lines and self.lines[-1].get("type") == "end":
                    break
        except Exception as e:  # reported by the checks
            self.error = repr(e)


def scenario_worker_kill(c):
    status, _, rec = c.submit(c.apis[0], sphere_ply(400, 7), "kill-me")
    check(status == 202, "submit: %s" % status)
    job_id = rec["id"]
    watcher = EventWatcher(c.apis[1], job_id)
    victim = poll(lambda: c.worker_running(job_id), 30, "a worker to start the job")
    # Mid-job: the record reports progress of the first attempt.
    poll(lambda: c.apis[1].json("GET", "/v1/jobs/" + job_id)[2]["progress"]["fraction"] > 0.1, 30, "progress")
    killed_at = time.monotonic()
    victim.kill(signal.SIGKILL)
    survivor = [w for w in c.workers if w is not victim][0]
    poll(lambda: (survivor.metric("takeovers_total") or 0) >= 1, c.lease * 4 + 10, "the take-over")
    takeover_s = time.monotonic() - killed_at
    print("take-over %.2f s after the SIGKILL (lease %.1f s)" % (takeover_s, c.lease))
    # Idle is counted from the last heartbeat (every lease/3), take-overs are tried every lease/4:
    # about one lease after the kill; the bound leaves room for a loaded machine.
    check(takeover_s <= c.lease * 4 + 4, "take-over after %.1f s (lease %.1f)" % (takeover_s, c.lease))
    rec = c.wait_end(c.apis[0], job_id)
    check(rec["state"] == "succeeded", "ended %s %s" % (rec["state"], rec.get("error")))
    check(rec["attempts"] == 2, "attempts %s (want 2)" % rec["attempts"])
    watcher.join(30)
    check(watcher.error is None, "event stream: %s" % watcher.error)
    states = [l.get("state") for l in watcher.lines]
    check(watcher.lines and watcher.lines[-1].get("type") == "end" and watcher.lines[-1].get("state") == "succeeded",
          "the stream on the other replica ended with %s" % (watcher.lines[-1:] or None))
    check("running" in states, "the stream saw the job running: %s" % states)
    check(len(watcher.lines) >= 3, "the stream saw %d messages" % len(watcher.lines))


def scenario_api_kill(c):
    body = sphere_ply(150000, 11)  # 4.5 MB: half of it is past the 1 MiB spool buffer
    key = "half-upload"
    victim, other = c.apis
    s = socket.create_connection((victim.host, victim.port))
    s.sendall(("POST /v1/jobs?target_faces=200 HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
               "Idempotency-Key: %s\r\nContent-Length: %d\r\n\r\n" % (key, len(body))).encode())
    s.sendall(body[: len(body) // 2])
    tmp = os.path.join(c.store, "tmp")
    poll(lambda: any(os.path.getsize(os.path.join(tmp, f)) > 0 for f in os.listdir(tmp)), 20, "the spool to grow")
    victim.kill(signal.SIGKILL)
    s.close()
    status, _, rec = c.submit(other, body, key)
    check(status == 202, "the retry on the other replica: %s %s" % (status, rec))
    status2, _, rec2 = c.submit(other, body, key)
    check(status2 == 200 and rec2["id"] == rec["id"], "a second retry: %s %s" % (status2, rec2 and rec2.get("id")))
    end = c.wait_end(other, rec["id"])
    check(end["state"] == "succeeded", "ended %s" % end["state"])
    check(end["input"]["bytes"] == len(body), "input bytes %s of %d" % (end["input"].get("bytes"), len(body)))
    _, _, listing = other.json("GET", "/v1/jobs")
    check(len(listing["jobs"]) == 1, "%d jobs after the killed upload and its retry (want 1)" % len(listing["jobs"]))
    dirs = [d for d in os.listdir(os.path.join(c.store, "jobs"))]
    check(dirs == [rec["id"]], "job directories on the store: %s" % dirs)


def scenario_redis_restart(c):
    accepted = []
    for i in range(6):
        status, _, rec = c.submit(c.apis[i % 2], sphere_ply(300, 100 + i), "outage-%d" % i)
        check(status == 202, "submit %d: %s" % (i, status))
        accepted.append(rec["id"])
    # Some are running (1 s each), most still queued, when Redis goes away.
    poll(lambda: c.apis[0].metric("queue_pending") >= 1, 20, "a job running")
    c.redis.stop(signal.SIGTERM)
    for api in c.apis:
        poll(lambda: api.request("GET", "/readyz")[0] == 503, 10, "%s /readyz 503" % api.name)
    poll(lambda: c.workers[0].request("GET", "/readyz")[0] == 503, 10, "worker /readyz 503")
    status, hdrs, _ = c.submit(c.apis[1], sphere_ply(300, 999))
    check(status == 503 and "retry-after" in hdrs, "upload while Redis is down: %s %s" % (status, hdrs.get("retry-after")))
    status, hdrs, _ = c.apis[0].request("GET", "/v1/jobs/" + accepted[0])
    check(status == 503, "GET a job while Redis is down: %s" % status)
    outage_start = time.monotonic()
    # Down for a few seconds: long enough for running jobs to end while it is away.
    poll(lambda: time.monotonic() - outage_start > 3, 10, "the outage")
    c.redis.start()
    for api in c.apis:
        poll(lambda: api.request("GET", "/readyz")[0] == 200, 20, "%s /readyz 200 again" % api.name)
    for job_id in accepted:
        rec = c.wait_end(c.apis[1], job_id, 90)
        check(rec["state"] == "succeeded", "job %s after the outage: %s %s" % (job_id, rec["state"], rec.get("error")))
    status, _, listing = c.apis[0].json("GET", "/v1/jobs")
    check(len(listing["jobs"]) == len(accepted), "%d jobs listed after the restart (want %d)" % (len(listing["jobs"]), len(accepted)))
    status, _, rec = c.submit(c.apis[1], sphere_ply(300, 1000))
    check(status == 202, "an upload after the restart: %s" % status)


def scenario_worker_drain(c):
    status, _, rec = c.submit(c.apis[0], sphere_ply(400, 5), "drain-me")
    job_id = rec["id"]
    drained = poll(lambda: c.worker_running(job_id), 30, "a worker to start the job")
    poll(lambda: c.apis[1].json("GET", "/v1/jobs/" + job_id)[2]["progress"]["fraction"] > 0.1, 30, "progress")
    drained.proc.send_signal(signal.SIGTERM)
    code = drained.proc.wait(timeout=30)
    check(code == 0, "the drained worker exited %s" % code)
    check('"job handed back"' in drained.log(), "the drained worker handed its job back")
    rec = c.wait_end(c.apis[1], job_id)
    check(rec["state"] == "succeeded", "ended %s %s" % (rec["state"], rec.get("error")))
    check(rec["attempts"] == 1, "attempts %s (a hand-back is not an attempt)" % rec["attempts"])
    other = [w for w in c.workers if w is not drained][0]
    check(job_id in other.log(), "the other worker ran it")


def scenario_readme(c):
    """The README's ```sh blocks, unchanged, against one API replica of the cluster."""
    import re
    client = os.path.abspath(os.environ.get("QUADCLOUD_CLIENT", "")) if os.environ.get("QUADCLOUD_CLIENT") else ""
    if not client or not os.path.exists(client) or shutil.which("jq") is None:
        print("SKIP: the readme scenario needs QUADCLOUD_CLIENT=path/to/quadcloud and jq")
        raise SystemExit(77)
    readme = open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "README.md"), encoding="utf-8").read()
    blocks = re.findall(r"```sh\n([\s\S]*?)```", readme)
    check(len(blocks) >= 2, "README has %d sh blocks" % len(blocks))
    work = os.path.join(c.workdir, "readme")
    os.makedirs(work)
    with open(os.path.join(work, "scan.ply"), "wb") as f:
        f.write(sphere_ply(500, 3))
    with open(os.path.join(work, "readme.sh"), "w") as f:
        f.write("set -euo pipefail\n" + "\n".join(blocks))
    env = dict(os.environ, PATH=os.path.dirname(client) + ":" + os.environ["PATH"],
               QUADCLOUD_SERVER="http://%s:%d" % (c.apis[1].host, c.apis[1].port))
    r = subprocess.run(["bash", "readme.sh"], cwd=work, env=env, capture_output=True, text=True, timeout=180)
    check(r.returncode == 0, "README commands exited %d\nstdout:\n%s\nstderr:\n%s" % (r.returncode, r.stdout[-3000:], r.stderr[-3000:]))
    check(os.path.exists(os.path.join(work, "scan-quads.ply")), "scan-quads.ply downloaded")


def scenario_attempts(c):
    """A job that kills every worker that runs it ends failed/interrupted after --max-attempts 2."""
    status, _, rec = c.submit(c.apis[0], sphere_ply(400, 9), "poison")
    job_id = rec["id"]
    for attempt in (1, 2):
        victim = poll(lambda: next((w for w in c.workers if w.alive() and
                                    sum('"job started"' in l and job_id in l for l in w.log().splitlines()) >= 1
                                    and c.apis[1].json("GET", "/v1/jobs/" + job_id)[2]["attempts"] == attempt), None),
                      30, "attempt %d to start" % attempt)
        poll(lambda: c.apis[1].json("GET", "/v1/jobs/" + job_id)[2]["progress"]["fraction"] > 0.1, 30, "progress")
        victim.kill(signal.SIGKILL)
    # Both workers are dead now; a fresh one takes the job over and finds its attempts used up.
    c.workers.append(c.server("worker-2", "worker", c.worker_extra))
    rec = c.wait_end(c.apis[0], job_id)
    print("ended %s after %d attempts: %s" % (rec["state"], rec["attempts"], (rec.get("error") or {}).get("message")))
    check(rec["state"] == "failed" and (rec.get("error") or {}).get("code") == "interrupted",
          "ended %s %s (want failed/interrupted)" % (rec["state"], rec.get("error")))
    check(rec["attempts"] == 2, "attempts %s (want 2)" % rec["attempts"])
    check(poll(lambda: c.apis[0].metric("queue_stream_length") == 0, 10, "the stream to empty"), "entry acked")


def consumer_of(server):
    for line in server.log().splitlines():
        if '"redis backend"' in line:
            return json.loads(line)["consumer"]
    return None


def scenario_retention(c):
    """Redis mode expires what the embedded default expires (--retention 2 here), and sweeps orphans
    (--orphan-grace 1) and dead consumers (idle 3 leases, nothing pending)."""
    # An input whose create failed (Redis down) and a spool of a killed upload: no record names them.
    orphan = os.path.join(c.store, "jobs", "orphan0123456789")
    os.makedirs(orphan)
    with open(os.path.join(orphan, "input"), "wb") as f:
        f.write(sphere_ply(100, 1))
    spool = os.path.join(c.store, "tmp", "upload-orphan")
    with open(spool, "wb") as f:
        f.write(b"half an upload")
    jobs = []
    for i in range(3):
        status, _, rec = c.submit(c.apis[i % 2], sphere_ply(300, 40 + i), "keep-%d" % i)
        check(status == 202, "submit %d: %s %s" % (i, status, rec))
        jobs.append(rec["id"])
    for job_id in jobs:
        check(c.wait_end(c.apis[1], job_id)["state"] == "succeeded", "job %s succeeded" % job_id)
    # A worker that ran a job (Redis makes a consumer on its first delivery), killed idle: nothing
    # pending, and its name would stay in the group forever.
    victim = next(w for w in c.workers if any(c.worker_running(j) is w for j in jobs))
    live = [w for w in c.workers if w is not victim][0]
    dead_name = consumer_of(victim)
    check(dead_name and dead_name in c.redis_cli("XINFO", "CONSUMERS", "qc:queue", "workers"),
          "the worker's consumer %s is in the group" % dead_name)
    victim.kill(signal.SIGKILL)
    first = jobs[0]
    # Results: 410 from either replica once expired (as the embedded default), files gone.
    for api in c.apis:
        poll(lambda: api.request("GET", "/v1/jobs/%s/result" % first)[0] == 410, 30, "410 for the expired result")
    status, _, rec = c.apis[0].json("GET", "/v1/jobs/" + first)
    check(status == 404 or rec.get("expired") is True, "the record says expired: %s %s" % (status, rec))
    for job_id in jobs:
        poll(lambda: not os.path.exists(os.path.join(c.store, "jobs", job_id)), 30, "job %s's files to go" % job_id)
    # Records: gone one retention later (404), with their events, idempotency keys and index entries.
    for job_id in jobs:
        poll(lambda: c.apis[1].request("GET", "/v1/jobs/" + job_id)[0] == 404, 30, "404 for %s" % job_id)
    keys = ["qc:job:%s" % j for j in jobs] + ["qc:job:%s:events" % j for j in jobs] + ["qc:idem:keep-%d" % i for i in range(3)]
    check(c.redis_cli("EXISTS", *keys).strip() == "(integer) 0", "keys of expired jobs left: %s" %
          [k for k in keys if c.redis_cli("EXISTS", k).strip() != "(integer) 0"])
    poll(lambda: c.redis_cli("ZCARD", "qc:jobs").strip() == "(integer) 0", 30, "the job index to empty")
    status, _, rec = c.submit(c.apis[0], sphere_ply(300, 40), "keep-0")
    check(status == 202 and rec["id"] != first, "the expired key makes a new job: %s %s" % (status, rec.get("id")))
    # Orphans: past the grace, deleted; the new job's directory stays.
    poll(lambda: not os.path.exists(orphan) and not os.path.exists(spool), 30, "the orphan input and spool to go")
    check(os.path.isdir(os.path.join(c.store, "jobs", rec["id"])) or
          c.apis[0].json("GET", "/v1/jobs/" + rec["id"])[2].get("state") in ("succeeded", "failed"),
          "a live job's directory was kept")
    # The dead worker's consumer left the group; the live worker still takes jobs (an idle consumer
    # may be pruned too: Redis makes it again on its next delivery).
    poll(lambda: dead_name not in c.redis_cli("XINFO", "CONSUMERS", "qc:queue", "workers"), 30, "the dead consumer to go")
    check(c.wait_end(c.apis[0], rec["id"])["state"] == "succeeded", "the job after the sweeps succeeded")
    check(c.worker_running(rec["id"]) is live, "the live worker ran the last job")
    print("pruned consumers: %s, orphans: %s" % (sum(a.metric("consumers_pruned_total") or 0 for a in c.apis + [live]),
                                               sum(a.metric("sweep_orphans_total") or 0 for a in c.apis + [live])))


SCENARIOS = {
    "attempts": (scenario_attempts, dict(engine_steps=20, engine_step_ms=100, worker_extra=["--max-attempts", "2"])),
    "retention": (scenario_retention, dict(engine_steps=2, engine_step_ms=10,
                                           extra=["--retention", "2", "--orphan-grace", "1"])),
    "readme": (scenario_readme, dict(engine_steps=2, engine_step_ms=10)),
    "round-robin": (scenario_round_robin, dict(engine_steps=2, engine_step_ms=10)),
    "worker-kill": (scenario_worker_kill, dict(engine_steps=20, engine_step_ms=100, lease=1.5)),
    "api-kill": (scenario_api_kill, dict(engine_steps=2, engine_step_ms=10)),
    "redis-restart": (scenario_redis_restart, dict(engine_steps=10, engine_step_ms=100)),
    # worker-0 has --grace 0.3: the job it runs is handed back; worker-1 waits 10 s
    "worker-drain": (scenario_worker_drain, dict(engine_steps=20, engine_step_ms=100, grace=(0.3, 0.3))),
}


def main():
    if len(sys.argv) != 3 or sys.argv[1] not in SCENARIOS:
        print(__doc__)
        return 2
    if shutil.which("redis-server") is None:
        print("SKIP: redis-server is not installed (scripts/setup.sh installs it)")
        return 77
    fn, kwargs = SCENARIOS[sys.argv[1]]
    started = time.monotonic()
    c = Cluster(sys.argv[2], **kwargs)
    try:
        fn(c)
    except AssertionError as e:
        check(False, str(e))
    finally:
        c.close()
    print("%s: %s in %.1f s" % (sys.argv[1], "FAILED" if failures else "passed", time.monotonic() - started))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
