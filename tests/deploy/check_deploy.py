#!/usr/bin/env python3
"""Checks of the deployment files that need no Docker engine and no cluster.

  check_deploy.py dockerfile SOURCE_DIR
      docker/Dockerfile: a builder stage that runs scripts/setup.sh, a runtime stage on debian:12
      that installs docker/runtime-packages.txt and copies only the installed tree from the
      builder, a non-root USER, a HEALTHCHECK on /livez, the server as ENTRYPOINT; .dockerignore
      keeps local builds, job stores and .git out of the build context.
  check_deploy.py runtime-libs SOURCE_DIR BINARY...
      Every shared library the binaries load belongs to a package of docker/runtime-packages.txt
      or to one of their (installed, recursive) dependencies.
  check_deploy.py compose SOURCE_DIR
      docker/compose.yaml (YAML, anchors merged): Redis with appendonly yes, two API replicas and two
      workers of one image, each with the Redis URL of the redis service, one shared named volume
      mounted by all of them at the store directory.
  check_deploy.py kubernetes SOURCE_DIR
      deploy/kubernetes/*.yaml: every document has apiVersion, kind and name; an API Deployment and
      its Service, a worker Deployment, a Redis StatefulSet with AOF, a ReadWriteMany claim every
      quadcloud pod mounts; probes on /livez and /readyz and resource requests on every container;
      selectors match their pods' labels; the optional KEDA ScaledObject targets the worker
      Deployment and reads the stream and group the server uses (server/redis/redis_queue.h).
Exits 1 with a message per failed check.
"""
import os
import re
import subprocess
import sys

failures = []


def check(cond, message):
    if not cond:
        failures.append(message)


def dockerfile_instructions(path):
    """(instruction, arguments) pairs, continuation lines joined, comments dropped."""
    out, pending = [], ""
    with open(path, encoding="utf-8") as f:
        for raw in f:
            line = raw.rstrip("\n")
            if not pending and (not line.strip() or line.lstrip().startswith("#")):
                continue
            if line.endswith("\\"):
                pending += line[:-1] + " "
                continue
            line = pending + line
            pending = ""
            word, _, rest = line.strip().partition(" ")
            out.append((word.upper(), rest.strip()))
    check(not pending, f"{path}: ends inside a continued line")
    return out


def check_dockerfile(src):
    path = os.path.join(src, "docker", "Dockerfile")
    stages = []  # [{"from": ..., "name": ..., "body": [(ins, args)]}]
    for ins, args in dockerfile_instructions(path):
        if ins == "FROM":
            m = re.match(r"(\S+)(?:\s+AS\s+(\S+))?$", args, re.IGNORECASE)
            check(m is not None, f"FROM line not understood: {args}")
            stages.append({"from": m.group(1) if m else args, "name": m.group(2) if m else None, "body": []})
        else:
            check(bool(stages), f"{ins} before the first FROM")
            if stages:
                stages[-1]["body"].append((ins, args))
    check(len(stages) >= 2, f"want a builder and a runtime stage, found {len(stages)} stage(s)")
    if len(stages) < 2:
        return
    builder, runtime = stages[0], stages[-1]
    check(builder["from"] == "debian:12" and runtime["from"] == "debian:12", "both stages start from debian:12")
    check(builder["name"] is not None, "the builder stage is named (FROM debian:12 AS builder)")
    runs = lambda st: " ".join(a for i, a in st["body"] if i == "RUN")
    check("scripts/setup.sh" in runs(builder), "the builder runs scripts/setup.sh, as the README does")
    check("setup.sh" not in runs(runtime), "the runtime stage does not run the build setup")
    check("runtime-packages.txt" in runs(runtime), "the runtime stage installs docker/runtime-packages.txt")
    copies = [a for i, a in runtime["body"] if i == "COPY"]
    check(any(f"--from={builder['name']}" in c for c in copies), "the runtime stage copies from the builder")
    check(not any(re.match(r"^\.\s", c) for c in copies), "the runtime stage does not copy the source tree")
    users = [a for i, a in runtime["body"] if i == "USER"]
    check(bool(users) and users[-1].split(":")[0] not in ("root", "0"), f"the runtime stage ends as a non-root USER, got {users}")
    health = [a for i, a in runtime["body"] if i == "HEALTHCHECK"]
    check(len(health) == 1 and "/livez" in health[0], "one HEALTHCHECK on /livez")
    entry = [a for i, a in runtime["body"] if i == "ENTRYPOINT"]
    check(bool(entry) and "quadcloud-server" in entry[-1], "the ENTRYPOINT is quadcloud-server")
    ignore_path = os.path.join(src, ".dockerignore")
    check(os.path.exists(ignore_path), ".dockerignore exists")
    if os.path.exists(ignore_path):
        with open(ignore_path, encoding="utf-8") as f:
            ignored = {l.strip() for l in f if l.strip() and not l.startswith("#")}
        for want in ("build*/", ".git/", "quadcloud-data/"):
            check(want in ignored, f".dockerignore lists {want}")


def runtime_packages(src):
    with open(os.path.join(src, "docker", "runtime-packages.txt"), encoding="utf-8") as f:
        return [l.strip() for l in f if l.strip() and not l.startswith("#")]


def installed_packages():
    """{name: set of names it depends on (every alternative)} for every installed package, one dpkg-query."""
    r = subprocess.run(["dpkg-query", "-W", "-f=${Package}\t${Status}\t${Depends}, ${Pre-Depends}\n"],
                       capture_output=True, text=True, check=True)
    packages = {}
    for line in r.stdout.splitlines():
        name, status, depends = (line.split("\t") + ["", ""])[:3]
        if "install ok installed" not in status:
            continue
        deps = set()
        for clause in depends.split(","):
            for alt in clause.split("|"):
                dep = alt.strip().split(" ")[0].split(":")[0]
                if dep:
                    deps.add(dep)
        packages[name] = deps
    return packages


def library_owners(libs):
    """{library path: [owning packages]} by one `dpkg -S` over the real and the linked paths."""
    paths = sorted({p for lib in libs for p in (lib, os.path.realpath(lib))})
    r = subprocess.run(["dpkg", "-S"] + paths, capture_output=True, text=True)
    by_path = {}
    for line in r.stdout.splitlines():
        pkgs, _, path = line.partition(": ")
        by_path[path.strip()] = [p.split(":")[0].strip() for p in pkgs.split(",")]
    return {lib: by_path.get(os.path.realpath(lib)) or by_path.get(lib) or [] for lib in libs}


def check_runtime_libs(src, binaries):
    installed = installed_packages()
    closure, todo = set(), list(runtime_packages(src))
    for p in todo:
        check(p in installed, f"runtime package {p} is not installed here: cannot check it")
    while todo:
        p = todo.pop()
        if p in closure or p not in installed:
            continue
        closure.add(p)
        todo.extend(d for d in installed[p] if d not in closure)
    for binary in binaries:
        out = subprocess.run(["ldd", binary], capture_output=True, text=True, check=True).stdout
        libs = [m.group(1) for m in (re.search(r"=>\s+(/\S+)", l) for l in out.splitlines()) if m]
        check(bool(libs), f"{binary}: ldd lists no shared library")
        for lib, owners in library_owners(libs).items():
            check(bool(owners), f"{binary}: {lib} belongs to no Debian package")
            check(any(o in closure for o in owners),
                  f"{binary}: {lib} (package {', '.join(owners)}) is not in docker/runtime-packages.txt's closure")


def env_of(container):
    """{name: value} of a container's env (Kubernetes list or compose mapping)."""
    env = container.get("env") or container.get("environment") or {}
    if isinstance(env, list):
        return {e.get("name"): str(e.get("value")) for e in env if isinstance(e, dict)}
    return {k: str(v) for k, v in env.items()}


def queue_defaults(src):
    """The stream key and group the server's queue uses, from server/redis/redis_queue.h."""
    with open(os.path.join(src, "server", "redis", "redis_queue.h"), encoding="utf-8") as f:
        text = f.read()
    stream = re.search(r'std::string stream = "([^"]+)"', text)
    group = re.search(r'std::string group = "([^"]+)"', text)
    return (stream.group(1) if stream else None, group.group(1) if group else None)


def check_compose(src):
    import yaml
    path = os.path.join(src, "docker", "compose.yaml")
    with open(path, encoding="utf-8") as f:
        doc = yaml.safe_load(f)
    services = doc.get("services") or {}
    redis = [n for n, s in services.items() if "redis" in str(s.get("image", ""))]
    check(len(redis) == 1, f"one Redis service, found {redis}")
    if redis:
        command = " ".join(map(str, services[redis[0]].get("command") or []))
        check("--appendonly yes" in command, "Redis runs with --appendonly yes")
    roles = {}
    volumes = set()
    for name, svc in services.items():
        if name in redis:
            continue
        env = env_of(svc)
        roles.setdefault(env.get("QUADCLOUD_ROLE", "all"), []).append(name)
        check(str(svc.get("image", "")).startswith("quadcloud"), f"{name} runs the quadcloud image")
        check(bool(redis) and env.get("QUADCLOUD_REDIS_URL", "").startswith(f"redis://{redis[0] if redis else ''}:"),
              f"{name}: QUADCLOUD_REDIS_URL names the redis service")
        store = env.get("QUADCLOUD_STORE_DIR")
        mounts = [str(v) for v in svc.get("volumes") or []]
        mounted = [m.split(":")[0] for m in mounts if store and m.split(":")[1:2] == [store]]
        check(len(mounted) == 1, f"{name}: its store directory {store} is a mounted volume ({mounts})")
        volumes.update(mounted)
    check(len(roles.get("api", [])) >= 2, f"two API replicas, found {roles.get('api')}")
    check(len(roles.get("worker", [])) >= 2, f"two workers, found {roles.get('worker')}")
    check(len(volumes) == 1, f"every replica and worker shares one volume, found {sorted(volumes)}")
    check(all(v in (doc.get("volumes") or {}) for v in volumes), "the shared volume is declared under volumes:")


def check_kubernetes(src):
    import yaml
    folder = os.path.join(src, "deploy", "kubernetes")
    docs = []
    for name in sorted(os.listdir(folder)):
        if name.endswith((".yaml", ".yml")):
            with open(os.path.join(folder, name), encoding="utf-8") as f:
                for d in yaml.safe_load_all(f):
                    if d is None:
                        continue
                    check(all(k in d for k in ("apiVersion", "kind")) and d.get("metadata", {}).get("name"),
                          f"{name}: a document without apiVersion, kind or metadata.name")
                    docs.append((name, d))
    by_kind = {}
    for name, d in docs:
        by_kind.setdefault(d.get("kind"), []).append(d)
    pvcs = {d["metadata"]["name"]: d for d in by_kind.get("PersistentVolumeClaim", [])}
    rwx = [n for n, d in pvcs.items() if "ReadWriteMany" in d["spec"].get("accessModes", [])]
    check(len(rwx) == 1, f"one ReadWriteMany PersistentVolumeClaim, found {rwx}")
    deployments = {}
    for d in by_kind.get("Deployment", []):
        pod = d["spec"]["template"]
        labels = pod["metadata"].get("labels", {})
        selector = d["spec"]["selector"].get("matchLabels", {})
        check(selector and all(labels.get(k) == v for k, v in selector.items()),
              f"Deployment {d['metadata']['name']}: its selector matches its pods")
        for c in pod["spec"]["containers"]:
            role = env_of(c).get("QUADCLOUD_ROLE")
            deployments.setdefault(role, []).append(d)
            check(c.get("livenessProbe", {}).get("httpGet", {}).get("path") == "/livez",
                  f"{d['metadata']['name']}: livenessProbe on /livez")
            check(c.get("readinessProbe", {}).get("httpGet", {}).get("path") == "/readyz",
                  f"{d['metadata']['name']}: readinessProbe on /readyz")
            check(bool(c.get("resources", {}).get("requests")), f"{d['metadata']['name']}: resource requests")
            check(env_of(c).get("QUADCLOUD_REDIS_URL", "").startswith("redis://"), f"{d['metadata']['name']}: a Redis URL")
            store = env_of(c).get("QUADCLOUD_STORE_DIR")
            mounts = {m["mountPath"]: m["name"] for m in c.get("volumeMounts", [])}
            volumes = {v["name"]: v.get("persistentVolumeClaim", {}).get("claimName") for v in pod["spec"].get("volumes", [])}
            check(store in mounts and volumes.get(mounts[store]) in rwx,
                  f"{d['metadata']['name']}: {store} is the ReadWriteMany claim")
    check(len(deployments.get("api", [])) == 1, "one API Deployment (QUADCLOUD_ROLE=api)")
    check(len(deployments.get("worker", [])) == 1, "one worker Deployment (QUADCLOUD_ROLE=worker)")
    api_labels = deployments["api"][0]["spec"]["template"]["metadata"]["labels"] if deployments.get("api") else {}
    services = [s for s in by_kind.get("Service", []) if s["spec"].get("selector") and
                all(api_labels.get(k) == v for k, v in s["spec"]["selector"].items())]
    check(len(services) == 1, "one Service selects the API pods")
    sts = by_kind.get("StatefulSet", [])
    check(len(sts) == 1, "one StatefulSet (Redis)")
    if sts:
        c = sts[0]["spec"]["template"]["spec"]["containers"][0]
        check("redis" in c.get("image", ""), "the StatefulSet runs Redis")
        check("--appendonly yes" in " ".join(c.get("args", []) + c.get("command", [])), "Redis with --appendonly yes")
        check(bool(sts[0]["spec"].get("volumeClaimTemplates")), "Redis keeps its AOF on a volume claim")
    stream, group = queue_defaults(src)
    for so in by_kind.get("ScaledObject", []):
        check(deployments.get("worker") and so["spec"]["scaleTargetRef"]["name"] == deployments["worker"][0]["metadata"]["name"],
              "the ScaledObject scales the worker Deployment")
        for t in so["spec"]["triggers"]:
            m = t.get("metadata", {})
            check(t.get("type") == "redis-streams" and m.get("stream") == stream and m.get("consumerGroup") == group,
                  f"the ScaledObject reads stream {stream} group {group}, got {m.get('stream')} {m.get('consumerGroup')}")


def main():
    if len(sys.argv) < 3 or sys.argv[1] not in ("dockerfile", "runtime-libs", "compose", "kubernetes"):
        print(__doc__)
        return 2
    if sys.argv[1] == "dockerfile":
        check_dockerfile(sys.argv[2])
    elif sys.argv[1] == "compose":
        check_compose(sys.argv[2])
    elif sys.argv[1] == "kubernetes":
        check_kubernetes(sys.argv[2])
    else:
        check_runtime_libs(sys.argv[2], sys.argv[3:])
    for f in failures:
        print("FAIL:", f)
    print(f"{sys.argv[1]}: {'ok' if not failures else str(len(failures)) + ' check(s) failed'}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
