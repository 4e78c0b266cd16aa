"""Safe defaults (issue #7 item 5): every listener binds 127.0.0.1 unless the user names an
address; numpy arrays are loaded with ``allow_pickle=False``; no input is ever evaluated.

Each property is checked twice where it can be: by behaviour (bind a real socket on loopback
and read its address; feed a pickled gain file and a config value that is Python code and
check nothing ran) and by a scan of the sources (ast) so a new call site cannot slip in.
Signed WIND_COV accepted by a signing pymavlink receiver: tests/onboard/test_decode.py and
tests/onboard/test_wind_cov.py (not repeated here).
"""

from __future__ import annotations

import ast
import asyncio
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from onboard.sources.live import DEFAULT_UDP_HOST, open_link, parse_link_url

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("onboard", "sitl", "offline_synth", "bench")
NOMINAL = REPO / "onboard" / "data" / "mtd_nominal.npz"


def _sources() -> list[Path]:
    return [p for pkg in PACKAGES for p in sorted((REPO / pkg).rglob("*.py"))]


# ---------------------------------------------------------------------------- listeners
def test_udpin_without_a_host_listens_on_loopback_only() -> None:
    assert DEFAULT_UDP_HOST == "127.0.0.1"
    assert parse_link_url("udpin:14550").host == "127.0.0.1"
    assert parse_link_url("udp:14550").host == "127.0.0.1"

    async def bound(url: str) -> str:
        link = open_link(url, request_streams=False, log=lambda m: None)
        await link.open(lambda batch: None)
        try:
            assert link.local_address is not None
            return link.local_address[0]
        finally:
            await link.close()

    assert asyncio.run(bound("udpin:0")) == "127.0.0.1"
    assert asyncio.run(bound("udpin:127.0.0.2:0")) == "127.0.0.2"  # a named address is used


@pytest.mark.network
def test_run_cli_reports_a_loopback_listener(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "onboard", "run", "--connect", "udpin:0",
                        "--gain", str(NOMINAL), "--duration", "0.5", "--out", str(tmp_path / "o.csv")],
                       cwd=REPO, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "listening on udpin:127.0.0.1:" in r.stderr


def test_sitl_udp_socket_binds_loopback_by_default() -> None:
    from sitl.cli import build_parser
    from sitl.mavlink_out import UdpLink

    link = UdpLink(("127.0.0.1", 9))
    try:
        assert link.local_address[0] == "127.0.0.1"
    finally:
        link.close()
    a = build_parser().parse_args(["fly"])
    assert a.udp_bind == ("127.0.0.1", 0)


def _tcp_listeners(port: int) -> list[str]:
    """Local addresses (hex, /proc/net/tcp{,6}) of sockets listening on `port`."""
    out = []
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for ln in lines:
            f = ln.split()
            addr, p = f[1].rsplit(":", 1)
            if int(p, 16) == port and f[3] == "0A":  # TCP_LISTEN
                out.append(addr)
    return out


@pytest.mark.network
def test_rerun_serve_binds_loopback_only() -> None:
    pytest.importorskip("rerun")
    if not Path("/proc/net/tcp").exists():
        pytest.skip("needs /proc/net/tcp")
    from onboard.sinks.rerun_sink import RerunSink

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sink = RerunSink.serve(port=port)
    try:
        addrs = _tcp_listeners(port)
        assert addrs and all(a == "0100007F" for a in addrs), addrs  # 127.0.0.1, little-endian hex
    finally:
        sink.close()


# ---------------------------------------------------------------------------- no pickle, no eval
class _Payload:
    """Unpickling this would create the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str, str]]:
        return (open, (str(self.marker), "w"))


def test_pickled_gain_file_is_refused_and_nothing_runs(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    with np.load(NOMINAL, allow_pickle=False) as npz:
        members = {k: npz[k] for k in npz.files}
    obj = np.empty(1, dtype=object)
    obj[0] = _Payload(marker)
    members["Phi"] = obj
    bad = tmp_path / "pickled.npz"
    np.savez(bad, **members)  # object arrays are stored pickled
    r = subprocess.run([sys.executable, "-m", "onboard", "replay", str(tmp_path / "x.tlog"),
                        "--gain", str(bad)],
                       cwd=REPO, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 3, r.stderr
    assert "Traceback" not in r.stderr and not marker.exists()
    with np.load(bad, allow_pickle=True) as npz:
        npz["Phi"]  # the payload is live: unpickled, it creates the file
    assert marker.exists()


def test_config_values_are_data_not_code(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    cfg = tmp_path / "c.toml"
    cfg.write_text(f"gain = \"__import__('pathlib').Path('{marker}').touch()\"\n")
    r = subprocess.run([sys.executable, "-m", "onboard", "replay", str(tmp_path / "x.tlog"),
                        "--config", str(cfg)],
                       cwd=REPO, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 3 and not marker.exists()  # taken as a (missing) gain file path


def _calls(tree: ast.AST) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)]


def _name(func: ast.expr) -> str:
    parts = []
    while isinstance(func, ast.Attribute):
        parts.append(func.attr)
        func = func.value
    if isinstance(func, ast.Name):
        parts.append(func.id)
    return ".".join(reversed(parts))


def test_sources_never_evaluate_or_unpickle_input() -> None:
    """No eval/exec/compile, no pickle/marshal/shelve, no yaml.load, no shell=True; every
    numpy load passes allow_pickle=False explicitly."""
    problems = []
    for path in _sources():
        tree = ast.parse(path.read_text(), str(path))
        rel = path.relative_to(REPO)
        for node in ast.walk(tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                for m in mods:
                    if m.split(".")[0] in ("pickle", "marshal", "shelve", "dill", "cloudpickle"):
                        problems.append(f"{rel}:{node.lineno}: imports {m}")
        for c in _calls(tree):
            n = _name(c.func)
            kws = {k.arg: k.value for k in c.keywords}
            if n in ("eval", "exec", "compile", "__import__"):
                problems.append(f"{rel}:{c.lineno}: {n}()")
            if n.endswith("yaml.load") or n == "yaml.unsafe_load":
                problems.append(f"{rel}:{c.lineno}: {n}()")
            if n in ("np.load", "numpy.load"):
                v = kws.get("allow_pickle")
                if not (isinstance(v, ast.Constant) and v.value is False):
                    problems.append(f"{rel}:{c.lineno}: {n}() without allow_pickle=False")
            sh = kws.get("shell")
            if n.startswith("subprocess.") and isinstance(sh, ast.Constant) and sh.value is True:
                problems.append(f"{rel}:{c.lineno}: subprocess with shell=True")
    assert not problems, problems


def test_sources_bind_only_loopback_literals() -> None:
    """Every socket bind with a literal host uses 127.0.0.1; no literal 0.0.0.0 / "" / "::"
    bind address anywhere (an address the user names comes in as a variable)."""
    problems = []
    for path in _sources():
        tree = ast.parse(path.read_text(), str(path))
        for c in _calls(tree):
            if _name(c.func).endswith(".bind") and c.args and isinstance(c.args[0], ast.Tuple):
                host = c.args[0].elts[0]
                if isinstance(host, ast.Constant) and host.value != "127.0.0.1":
                    problems.append(f"{path.relative_to(REPO)}:{c.lineno}: bind({host.value!r}, ...)")
            for k in c.keywords:
                if k.arg in ("bind_ip", "host", "bind") and isinstance(k.value, ast.Constant) \
                        and k.value.value in ("0.0.0.0", "", "::"):
                    problems.append(f"{path.relative_to(REPO)}:{c.lineno}: {k.arg}={k.value.value!r}")
        for node in ast.walk(tree):
            if isinstance(node, ast.Tuple) and node.elts and isinstance(node.elts[0], ast.Constant) \
                    and node.elts[0].value in ("0.0.0.0", "::") and len(node.elts) == 2:
                problems.append(f"{path.relative_to(REPO)}:{node.lineno}: address {node.elts[0].value!r}")
    assert not problems, problems
