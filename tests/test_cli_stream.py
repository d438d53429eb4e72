"""`stewart-console stream --udp HOST:PORT FILE`: the poses of a file as datagrams of the
configured text format, at the file's own timestamps (a receiver on loopback checks both)."""
from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from control_core.planning.stream_format import StreamFormat

REPO = Path(__file__).resolve().parent.parent


def test_stream_sends_each_sample_at_its_time(tmp_path):
    csv = tmp_path / "poses.csv"
    rows = ["t,x,y,z,alpha,beta,gamma"] + [f"{k * 0.02:.2f},{k * 0.1:.1f},0,90,0,{k * 0.5:.1f},0" for k in range(26)]
    csv.write_text("\n".join(rows) + "\n")
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    port = rx.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "stream", "--udp", f"127.0.0.1:{port}", str(csv)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    got, times = [], []
    with rx:
        for _ in range(26):
            data = rx.recv(1024)
            times.append(time.monotonic())
            got.append(StreamFormat().parse(data))
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out
    assert "sent 26 of 26" in out
    poses = np.array(got)
    np.testing.assert_allclose(poses[:, 0], np.arange(26) * 0.1, atol=1e-12)
    np.testing.assert_allclose(poses[:, 4], np.arange(26) * 0.5, atol=1e-12)  # degrees on the wire
    assert times[-1] - times[0] >= 0.45  # 25 intervals of 20 ms, never faster than the file


def test_stream_refuses_a_bad_address_and_a_bad_file(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,z,alpha,beta,gamma\n0,0,0,90,0,0,0\n0,0,0,91,0,0,0\n")  # t not increasing
    for args in (["--udp", "nohost", str(bad)], ["--udp", "127.0.0.1:70000", str(bad)]):
        res = subprocess.run([sys.executable, "-m", "server.cli", "stream", *args], cwd=REPO,
                             capture_output=True, text=True, timeout=30)
        assert res.returncode == 2 and ("HOST:PORT" in res.stderr or "1..65535" in res.stderr), res.stderr
    res = subprocess.run([sys.executable, "-m", "server.cli", "stream", "--udp", "127.0.0.1:9", str(bad)],
                         cwd=REPO, capture_output=True, text=True, timeout=30)
    assert res.returncode == 2 and "line 3, column t" in res.stderr, res.stderr


def test_stream_sends_from_the_port_it_is_told(tmp_path):
    """--from-port P: every datagram comes from local port P (a stream may name it as its source)."""
    csv = tmp_path / "poses.csv"
    csv.write_text("t,x,y,z,alpha,beta,gamma\n0,0,0,90,0,0,0\n0.02,0,0,90.1,0,0,0\n0.04,0,0,90.2,0,0,0\n")
    free = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    free.bind(("127.0.0.1", 0))
    from_port = free.getsockname()[1]
    free.close()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "stream", "--udp", f"127.0.0.1:{rx.getsockname()[1]}",
                             "--from-port", str(from_port), str(csv)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    with rx:
        senders = {rx.recvfrom(1024)[1][1] for _ in range(3)}
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0 and senders == {from_port}, out
    assert f":{from_port}" in out
    res = subprocess.run([sys.executable, "-m", "server.cli", "stream", "--udp", "127.0.0.1:9", "--from-port", "70000",
                          str(csv)], cwd=REPO, capture_output=True, text=True, timeout=30)
    assert res.returncode == 2 and "0..65535" in res.stderr, res.stderr
