#!/usr/bin/env python3
"""Service benchmarks (outside CI): what a heavy upload does to everyone else, how fast uploads are
accepted, and a lone job's time in the service against the CLI.

  upload-latency  /livez and GET /v1/jobs/{id} latency (p50/p99/max) while two uploads of
                  --upload-mb MB (one raw, one multipart) are in flight, server with --io-threads 1
  accept          time from the first byte to the 202 of a --ply-mb MB binary PLY on loopback
  job             a lone --points-point job: upload -> succeeded in the service (real engine)
                  against `quadcloud mesh` on the same cloud, --runs times, interleaved
  large           a --large-points-point tube (binary PLY, float32; kept in --cloud-dir) uploaded
                  to the real server on its default limits: upload -> 202, 202 -> succeeded, the
                  server's peak resident memory (VmHWM), and what the diagnostics say was streamed

  bench/service_bench.py --build build upload-latency accept job
"""
import argparse, http.client, json, os, socket, statistics, struct, subprocess, sys, tempfile, threading, time

def start_server(binary, data_dir, extra, env=None):
    p = subprocess.Popen([binary, "--listen", "127.0.0.1:0", "--data-dir", data_dir, "--log-level", "warn"] + extra,
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, text=True)
    line = p.stdout.readline().strip()
    assert line.startswith("listening on http://"), line
    host, port = line[len("listening on http://"):].rsplit(":", 1)
    return p, host, int(port)

def stop(p):
    p.terminate()
    try:
        p.wait(20)
    except subprocess.TimeoutExpired:
        p.kill()

def request(host, port, method, target, body=None, headers=None):
    c = http.client.HTTPConnection(host, port, timeout=120)
    c.request(method, target, body=body, headers=headers or {})
    r = c.getresponse()
    data = r.read()
    c.close()
    return r.status, data

def stream_upload(host, port, total_mb, multipart, result):
    header = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    pre = (b"--BOUND\r\nContent-Disposition: form-data; name=\"file\"\r\n\r\n" + header) if multipart else header
    post = b"\r\n--BOUND--\r\n" if multipart else b""
    block = b"\n" * (1 << 20)
    length = len(pre) + total_mb * len(block) + len(post)
    s = socket.create_connection((host, port))
    head = f"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Length: {length}\r\n"
    if multipart:
        head += "Content-Type: multipart/form-data; boundary=BOUND\r\n"
    t0 = time.monotonic()
    s.sendall(head.encode() + b"\r\n" + pre)
    for _ in range(total_mb):
        s.sendall(block)
    s.sendall(post)
    answer = s.recv(4096)
    result.append((time.monotonic() - t0, answer.split(b"\r\n", 1)[0].decode()))
    s.close()

def upload_latency(args):
    with tempfile.TemporaryDirectory(dir=args.tmp) as d:
        p, host, port = start_server(args.test_server, d + "/data", ["--io-threads", "1", "--max-upload-bytes", str(2 << 30)])
        try:
            st, body = request(host, port, "POST", "/v1/jobs", body=b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\n"
                               b"property float y\nproperty float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n")
            job = json.loads(body)["id"]
            results, lat = [], []
            ups = [threading.Thread(target=stream_upload, args=(host, port, args.upload_mb, mp, results)) for mp in (False, True)]
            for t in ups:
                t.start()
            i = 0
            conn = http.client.HTTPConnection(host, port, timeout=60)
            while any(t.is_alive() for t in ups):
                target = "/livez" if i % 2 else f"/v1/jobs/{job}"
                t0 = time.monotonic()
                conn.request("GET", target)
                r = conn.getresponse()
                r.read()
                lat.append((time.monotonic() - t0) * 1000)
                i += 1
                time.sleep(0.005)
            for t in ups:
                t.join()
            lat.sort()
            print(f"upload-latency: 2 x {args.upload_mb} MB (raw + multipart), --io-threads 1: {len(lat)} probes, "
                  f"p50 {statistics.median(lat):.1f} ms, p99 {lat[len(lat) * 99 // 100]:.1f} ms, max {lat[-1]:.1f} ms; "
                  f"uploads {[f'{s:.2f} s {a}' for s, a in results]}")
        finally:
            stop(p)

def binary_ply(path, mb):
    n = mb * (1 << 20) // 12
    with open(path, "wb") as f:
        f.write(f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty float x\nproperty float y\n"
                f"property float z\nend_header\n".encode())
        row = struct.pack("<fff", 0.5, 0.25, 0.125) * 65536
        left = n
        while left > 0:
            k = min(left, 65536)
            f.write(row[:12 * k])
            left -= k
    return n

def accept(args):
    with tempfile.TemporaryDirectory(dir=args.tmp) as d:
        ply = d + "/big.ply"
        binary_ply(ply, args.ply_mb)
        p, host, port = start_server(args.test_server, d + "/data", ["--max-upload-bytes", str(2 << 30)],
                                     env=dict(os.environ, QUADCLOUD_TEST_ENGINE_STEPS="1"))
        try:
            times = []
            for _ in range(args.runs):
                size = os.path.getsize(ply)
                with open(ply, "rb") as f:
                    s = socket.create_connection((host, port))
                    t0 = time.monotonic()
                    s.sendall(f"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Length: {size}\r\n\r\n".encode())
                    s.sendfile(f)
                    answer = s.recv(8192)
                    times.append(time.monotonic() - t0)
                    s.close()
                assert answer.startswith(b"HTTP/1.1 202"), answer[:200]
                job = json.loads(answer.split(b"\r\n\r\n", 1)[1])["id"]
                request(host, port, "DELETE", f"/v1/jobs/{job}")
            print(f"accept: {args.ply_mb} MB binary PLY -> 202 in median {statistics.median(times):.2f} s "
                  f"(runs {', '.join(f'{t:.2f}' for t in times)}; {args.ply_mb / statistics.median(times):.0f} MB/s)")
        finally:
            stop(p)

def job(args):
    sys.path.insert(0, os.path.dirname(__file__))
    with tempfile.TemporaryDirectory(dir=args.tmp) as d:
        cloud = d + "/cloud.ply"
        gen = os.path.join(args.build, "bench", "gen_cloud")
        if os.path.exists(gen):
            subprocess.run([gen, "sphere", str(args.points), cloud], check=True, stdout=subprocess.DEVNULL)
        else:
            sys.exit("bench/gen_cloud not built")
        cli = os.path.join(args.build, "client", "quadcloud")
        p, host, port = start_server(args.server, d + "/data", ["--workers", "1"] + args.server_args)
        try:
            svc, loc = [], []
            body = open(cloud, "rb").read()
            for _ in range(args.runs):
                t0 = time.monotonic()
                subprocess.run([cli, "mesh", cloud, "-o", d + "/out.ply"], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                loc.append(time.monotonic() - t0)
                t0 = time.monotonic()
                st, b = request(host, port, "POST", "/v1/jobs?format=ply", body=body)
                assert st == 202, b
                jid = json.loads(b)["id"]
                while True:
                    st, b = request(host, port, "GET", f"/v1/jobs/{jid}?wait=30")
                    j = json.loads(b)
                    if j["state"] in ("succeeded", "failed", "cancelled"):
                        break
                svc.append(time.monotonic() - t0)
                assert j["state"] == "succeeded", j
                st, diag = request(host, port, "GET", f"/v1/jobs/{jid}/diagnostics")
            d_json = json.loads(diag)
            print(f"job: {args.points} points, service upload->succeeded median {statistics.median(svc):.2f} s "
                  f"(runs {', '.join(f'{t:.2f}' for t in svc)}), CLI mesh median {statistics.median(loc):.2f} s "
                  f"(runs {', '.join(f'{t:.2f}' for t in loc)}), ratio {statistics.median(svc) / statistics.median(loc):.2f}; "
                  f"engine total_seconds in the service {d_json.get('total_seconds', 0):.2f}")
        finally:
            stop(p)

def peak_rss_mib(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float("nan")

def large(args):
    """A scanner-sized upload through HTTP: the body is sent with sendfile (never in this process's
    memory), the server spools it to disk and streams it through the reducing sink."""
    os.makedirs(args.cloud_dir, exist_ok=True)
    cloud = os.path.join(args.cloud_dir, f"tube_{args.large_points}.ply")
    if not os.path.exists(cloud):
        gen = os.path.join(args.build, "bench", "gen_cloud")
        subprocess.run([gen, "cylinder", str(args.large_points), cloud + ".part", "--float32"], check=True)
        os.rename(cloud + ".part", cloud)
    size = os.path.getsize(cloud)
    with tempfile.TemporaryDirectory(dir=args.tmp) as d:
        p, host, port = start_server(args.server, d + "/data", ["--workers", "1"] + args.server_args)
        try:
            rows = []
            for _ in range(args.runs):
                with open(cloud, "rb") as f:
                    s = socket.create_connection((host, port))
                    t0 = time.monotonic()
                    s.sendall(f"POST /v1/jobs?target_faces={args.faces} HTTP/1.1\r\nHost: x\r\n"
                              f"Content-Type: application/octet-stream\r\nContent-Length: {size}\r\n\r\n".encode())
                    s.sendfile(f)
                    answer = b""
                    while b"\r\n\r\n" not in answer or len(answer.split(b"\r\n\r\n", 1)[1]) == 0:
                        chunk = s.recv(65536)
                        if not chunk:
                            break
                        answer += chunk
                    t_accept = time.monotonic() - t0
                    s.close()
                assert answer.startswith(b"HTTP/1.1 202"), answer[:300]
                jid = json.loads(answer.split(b"\r\n\r\n", 1)[1])["id"]
                while True:
                    st, b = request(host, port, "GET", f"/v1/jobs/{jid}?wait=30")
                    j = json.loads(b)
                    if j["state"] in ("succeeded", "failed", "cancelled"):
                        break
                t_done = time.monotonic() - t0
                assert j["state"] == "succeeded", j
                st, diag = request(host, port, "GET", f"/v1/jobs/{jid}/diagnostics")
                dj = json.loads(diag)
                rows.append((t_accept, t_done, dj))
                request(host, port, "DELETE", f"/v1/jobs/{jid}")
            peak = peak_rss_mib(p.pid)
            inp = rows[-1][2].get("input", {})
            qm = rows[-1][2].get("quad_metrics", {})
            print(f"large: {args.large_points} points ({size / 1e9:.2f} GB PLY) over HTTP, {args.runs} runs: "
                  f"upload -> 202 median {statistics.median(r[0] for r in rows):.1f} s "
                  f"({size / 1e6 / statistics.median(r[0] for r in rows):.0f} MB/s), "
                  f"upload -> succeeded median {statistics.median(r[1] for r in rows):.1f} s "
                  f"(runs {', '.join(f'{r[1]:.1f}' for r in rows)}); server peak RSS {peak:.0f} MiB; "
                  f"streamed {inp.get('streamed')}, points_read {inp.get('points_read')}, "
                  f"kept {inp.get('points')}, faces {qm.get('topology', {}).get('faces')}, "
                  f"chi {qm.get('topology', {}).get('euler')}, loops {qm.get('topology', {}).get('boundary_loops')}")
        finally:
            stop(p)

def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", nargs="+", choices=["upload-latency", "accept", "job", "large"])
    ap.add_argument("--build", default="build")
    ap.add_argument("--upload-mb", type=int, default=400)
    ap.add_argument("--ply-mb", type=int, default=120)
    ap.add_argument("--points", type=int, default=100000)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--large-points", type=int, default=100000000)
    ap.add_argument("--faces", type=int, default=32000)
    ap.add_argument("--cloud-dir", default="/tmp/quadcloud-tubes", help="where the large tube is kept between runs")
    ap.add_argument("--tmp", default=None, help="where the data directories go (default: the system's)")
    ap.add_argument("--bin", default=None, help="server binary for every mode (e.g. an older build, for before/after)")
    ap.add_argument("--server-args", nargs=argparse.REMAINDER, default=[])
    args = ap.parse_args()
    args.server = os.path.join(args.build, "server", "quadcloud-server")
    args.test_server = os.path.join(args.build, "tests", "quadcloud-test-server")
    if args.bin:
        args.server = args.test_server = args.bin
    for w in args.what:
        {"upload-latency": upload_latency, "accept": accept, "job": job, "large": large}[w](args)

if __name__ == "__main__":
    main()
