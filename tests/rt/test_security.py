"""Locked-down defaults: a default run listens only on loopback (every socket of every process
enumerated from /proc), its ipc sockets live in a private folder, and no code builds pickle,
eval/exec or a shell from its input."""

from __future__ import annotations

import ast
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.monitor import alive, children_of

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("rt", "capture", "models", "distill", "bench")


# ------------------------------------------------------------------ /proc socket tables


def _hex_to_ip(text: str) -> str:
    """/proc/net/{tcp,udp}[6] address (little-endian 32-bit words in hex) -> dotted / ::."""
    import ipaddress

    raw = bytes.fromhex(text)
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
    return str(ipaddress.ip_address(words))


def socket_table() -> dict[int, tuple[str, str, int, str]]:
    """inode -> (protocol, local ip, local port, tcp state) for every inet socket here."""
    out = {}
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        path = Path("/proc/net") / proto
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            f = line.split()
            ip, port = f[1].split(":")
            out[int(f[9])] = (proto, _hex_to_ip(ip), int(port, 16), f[3])
    return out


def unix_table() -> dict[int, str]:
    """inode -> bound path for every unix socket with a path."""
    out = {}
    for line in Path("/proc/net/unix").read_text().splitlines()[1:]:
        f = line.split()
        if len(f) >= 8:
            out[int(f[6])] = f[7]
    return out


def socket_inodes(pid: int) -> set[int]:
    out = set()
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                out.add(int(target[8:-1]))
    except OSError:
        pass
    return out


def process_tree(pid: int) -> list[int]:
    tree, todo = [], [pid]
    while todo:
        p = todo.pop()
        tree.append(p)
        todo.extend(children_of(p))
    return tree


def listening(pids: list[int]) -> tuple[list[tuple], list[str]]:
    """(inet sockets that accept traffic: TCP LISTEN and bound UDP, unix socket paths)."""
    inet, unix = socket_table(), unix_table()
    found, paths = [], []
    for pid in pids:
        for inode in socket_inodes(pid):
            if inode in inet:
                proto, ip, port, state = inet[inode]
                if (proto.startswith("tcp") and state == "0A") or (
                        proto.startswith("udp") and port != 0):
                    found.append((pid, proto, ip, port))
            elif inode in unix:
                paths.append(unix[inode])
    return found, paths


def _loopback(ip: str) -> bool:
    import ipaddress

    return ipaddress.ip_address(ip).is_loopback


def test_the_proc_parser_reads_a_socket_we_bind() -> None:
    """The enumerator must see a listener (else the next test could not fail)."""
    import socket

    with socket.socket() as s, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
        s.bind(("0.0.0.0", 0))
        s.listen()
        u.bind(("127.0.0.1", 0))
        found, _ = listening([os.getpid()])
        got = {(proto, ip, port) for _, proto, ip, port in found}
        assert ("tcp", "0.0.0.0", s.getsockname()[1]) in got
        assert ("udp", "127.0.0.1", u.getsockname()[1]) in got
        assert not _loopback("0.0.0.0") and _loopback("::1")


def test_a_default_run_listens_only_on_loopback(tmp_path) -> None:
    """``dancingbox demo --web 0 --api --vmc``: every output on with its defaults; every
    socket any of its processes accepts traffic on is 127.0.0.1 / ::1, and its ipc sockets
    are in a folder only this user can enter."""
    cmd = [sys.executable, "-m", "rt.cli", "demo", "--seconds", "60", "--out", str(tmp_path),
           "--web", "0", "--api", "--vmc", "--quiet"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 90
        found: list[tuple] = []
        paths: list[str] = []
        while time.monotonic() < deadline and proc.poll() is None:
            tree = process_tree(proc.pid)
            found, paths = listening(tree)
            tcp_ports = {port for _, proto, _, port in found if proto.startswith("tcp")}
            udp = [f for f in found if f[1].startswith("udp")]
            # up: the web server, the API (5599) and the VMC sender's socket all exist
            if len(tree) >= 6 and 5599 in tcp_ports and len(tcp_ports) >= 2 and udp:
                break
            time.sleep(0.3)
        assert proc.poll() is None, proc.stderr.read()[-2000:]
        assert udp and 5599 in tcp_ports, found
        remote = [f for f in found if not _loopback(f[2])]
        assert not remote, f"listening beyond loopback: {remote}"
        dirs = {Path(p).parent for p in paths if p.startswith("/")}
        assert dirs, paths
        for d in dirs:
            st = d.stat()
            assert st.st_mode & 0o077 == 0 and st.st_uid == os.getuid(), (d, oct(st.st_mode))
        print(f"\ndefault run: {len(process_tree(proc.pid))} processes, listening "
              f"{sorted({(p, ip, port) for _, p, ip, port in found})}, ipc in {sorted(dirs)}")
    finally:
        kids = process_tree(proc.pid)[1:]
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
        for k in kids:
            if alive(k):
                os.kill(k, signal.SIGKILL)


# ------------------------------------------------------------------ no pickle, eval or shell


def _sources() -> list[Path]:
    return [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]


def _kw(call: ast.Call, name: str) -> ast.expr | None:
    return next((k.value for k in call.keywords if k.arg == name), None)


def dangerous(tree: ast.AST) -> list[str]:
    """What in ``tree`` could run data as code: pickle/marshal/shelve imports, eval/exec,
    os.system/popen, subprocess with shell=True, numpy loads with allow_pickle=True and
    torch.load without weights_only=True."""
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [
                node.module or ""]
            bad += [f"line {node.lineno}: import {m}" for m in mods
                    if m.split(".")[0] in ("pickle", "cPickle", "marshal", "shelve", "dill")]
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
        owner = f.value.id if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) \
            else ""
        if isinstance(f, ast.Name) and name in ("eval", "exec", "compile", "__import__"):
            bad.append(f"line {node.lineno}: {name}()")
        if owner == "os" and name in ("system", "popen", "execl", "execlp", "execv", "execvp"):
            bad.append(f"line {node.lineno}: os.{name}()")
        shell = _kw(node, "shell")
        if shell is not None and not (isinstance(shell, ast.Constant) and shell.value is False):
            bad.append(f"line {node.lineno}: shell=")
        if name == "load" and owner in ("np", "numpy"):
            ap = _kw(node, "allow_pickle")
            if ap is not None and not (isinstance(ap, ast.Constant) and ap.value is False):
                bad.append(f"line {node.lineno}: np.load(allow_pickle=...)")
        if name == "load" and owner == "torch":
            wo = _kw(node, "weights_only")
            if not (isinstance(wo, ast.Constant) and wo.value is True):
                bad.append(f"line {node.lineno}: torch.load without weights_only=True")
    return bad


def test_the_scanner_catches_each_pattern() -> None:
    code = ("import pickle\nfrom marshal import loads\neval(x)\nexec(y)\nos.system(c)\n"
            "subprocess.run(c, shell=True)\nnp.load(p, allow_pickle=True)\ntorch.load(p)\n"
            "torch.load(p, weights_only=True)\nnp.load(p)\nsubprocess.run(['ls'])\n")
    found = dangerous(ast.parse(code))
    assert len(found) == 8, found


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_code_runs_data(path: Path) -> None:
    found = dangerous(ast.parse(path.read_text(), str(path)))
    assert not found, f"{path.relative_to(ROOT)}: {found}"
