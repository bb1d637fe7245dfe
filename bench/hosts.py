"""The demo across test hosts against one host, and what mutual TLS costs (prints JSON).

    python bench/hosts.py [--repeats 2]     (root: it makes two network namespaces)

Back to back, ``--repeats`` times each: ``g2_grow_arm`` on one host (loopback,
no TLS), and across two namespaces joined by a veth pair (the launcher,
physics, recorder and modules 4-7 in one; modules 1-3 and their agent in
the other), once over plain TCP and once with mutual TLS and access
control. Reports each case's real-time factor (sim time over the run's
wall time, start-up included) and the physics server's steady one (its
own sim time over its own wall time), and the mTLS overhead: how much
longer the secured run's wall time is than the plain one's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.netns import HostNet, NamespacesUnavailable  # noqa: E402

GROW = str(ROOT / "scenarios" / "g2_grow_arm.toml")
PORT = 7447


def polybot(*args: str) -> list[str]:
    return [sys.executable, "-m", "deploy.cli", *args]


def one_run(argv: list[str], out: Path) -> dict:
    t0 = time.monotonic()
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        raise SystemExit(f"run failed: {done.stderr.strip()[-500:]}")
    s = json.loads((out / "summary.json").read_text())
    return {"rtf": round(s["real_time_factor"], 3),
            "steady_rtf": round(s["sim_time_s"] / s["sim_wall_time_s"], 3),
            "wall_time_s": round(s["wall_time_s"], 2), "process_wall_s": round(time.monotonic() - t0, 2),
            "success": s["success"]}


def manifest(net: HostNet, folder: Path, secure: bool) -> Path:
    scheme = "tls" if secure else "tcp"
    path = folder / f"hosts-{scheme}.toml"
    path.write_text(f"""[hosts.base]
[hosts.arm]
router = "{scheme}/{net.address(1)}:{PORT}"
[place]
supervisor = "base"
physics = "base"
recorder = "base"
modules = {{ arm = [1, 2, 3], base = [4, 5, 6, 7] }}
""" + ('[security]\ncerts = "certs"\n' if secure else ""))
    return path


def agent(net: HostNet, folder: Path, secure: bool) -> subprocess.Popen[str]:
    scheme = "tls" if secure else "tcp"
    argv = polybot("agent", "--name", "arm", "--listen", f"{scheme}/{net.address(1)}:{PORT}",
                   "--workdir", str(folder / "agent"))
    if secure:
        argv += ["--certs", str(folder / "certs")]
    proc = subprocess.Popen(net.run_in(1, argv), cwd=ROOT, stdout=subprocess.PIPE, text=True,
                            start_new_session=True)
    assert proc.stdout is not None and "router at" in proc.stdout.readline()
    return proc


def stop(proc: subprocess.Popen[str]) -> None:
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def summarise(runs: list[dict]) -> dict:
    return {"runs": runs, "rtf_median": statistics.median(r["rtf"] for r in runs),
            "steady_rtf_median": statistics.median(r["steady_rtf"] for r in runs),
            "wall_time_s_median": statistics.median(r["wall_time_s"] for r in runs)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args()
    try:
        net = HostNet(2, tag=f"pbb{os.getpid()}").create()
    except NamespacesUnavailable as err:
        print(json.dumps({"benchmark": "hosts", "skipped": f"no test hosts here: {err}"}))
        return
    cases: dict[str, list[dict]] = {"one_host": [], "two_namespaces_tcp": [],
                                    "two_namespaces_mtls": []}
    try:
        with tempfile.TemporaryDirectory(prefix="polybot-hosts-bench-") as tmp:
            folder = Path(tmp)
            plain, secure = manifest(net, folder, False), manifest(net, folder, True)
            subprocess.run(polybot("certs", "--hosts", str(secure), "--scenario", GROW),
                           cwd=ROOT, check=True, capture_output=True)
            for r in range(args.repeats):
                out = folder / f"one-{r}"
                cases["one_host"].append(one_run(
                    polybot("run", GROW, "--out", str(out), "--quiet"), out))
                for name, m, tls in (("two_namespaces_tcp", plain, False),
                                     ("two_namespaces_mtls", secure, True)):
                    a = agent(net, folder, tls)
                    try:
                        out = folder / f"{name}-{r}"
                        cases[name].append(one_run(net.run_in(0, polybot(
                            "run", GROW, "--hosts", str(m), "--out", str(out), "--quiet")), out))
                    finally:
                        stop(a)
    finally:
        net.destroy()
    result = {k: summarise(v) for k, v in cases.items()}
    tcp, tls = result["two_namespaces_tcp"], result["two_namespaces_mtls"]
    print(json.dumps({
        "benchmark": "hosts", "scenario": "g2_grow_arm", "repeats": args.repeats, **result,
        "two_namespaces_over_one_host_rtf": round(
            result["two_namespaces_mtls"]["rtf_median"] / result["one_host"]["rtf_median"], 3),
        "mtls_overhead_wall_pct": round(
            100 * (tls["wall_time_s_median"] / tcp["wall_time_s_median"] - 1), 1),
        "mtls_overhead_steady_pct": round(
            100 * (tcp["steady_rtf_median"] / tls["steady_rtf_median"] - 1), 1),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
    }, indent=2))


if __name__ == "__main__":
    main()
