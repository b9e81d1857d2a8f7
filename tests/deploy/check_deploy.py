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


def main():
    if len(sys.argv) < 3 or sys.argv[1] not in ("dockerfile", "runtime-libs"):
        print(__doc__)
        return 2
    if sys.argv[1] == "dockerfile":
        check_dockerfile(sys.argv[2])
    else:
        check_runtime_libs(sys.argv[2], sys.argv[3:])
    for f in failures:
        print("FAIL:", f)
    print(f"{sys.argv[1]}: {'ok' if not failures else str(len(failures)) + ' check(s) failed'}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
