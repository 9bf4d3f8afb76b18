"""The command line: bad input is one clear line and exit code 2; `sim serve` runs and stops cleanly."""

import os
import signal
import socket
import subprocess
import sys
import time

import cv2
import pytest
from pymavlink import mavutil

from app.cli.cli import main


def run_cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_local_ports_config(tmp_path, **mavlink):
    lines = ["mavlink:"] + [f"  {k}: {v}" for k, v in
                            {"offboard_local_port": 0, "gcs_local_port": 0, **mavlink}.items()]
    path = tmp_path / "sim.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("args, words", [
    (["sim", "snapshot", "--car", "nosuch", "--pose", "-6,0,-1.5,0", "--out", "x.png"], ["nosuch", "sedan"]),
    (["sim", "snapshot", "--pose", "-6,0", "--out", "x.png"], ["--pose", "4 comma-separated"]),
    (["sim", "snapshot", "--pose", "0,0,-0.5,0", "--out", "x.png"], ["inside"]),
    (["sim", "serve", "--start", "0,0,0", "--duration", "1"], ["inside the car"]),
    (["sim", "serve", "--start", "a,b,c"], ["--start"]),
    (["sim", "bench", "--seconds", "-1"], ["--seconds"]),
])
def test_bad_input_is_one_line_and_exit_2(capsys, args, words):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("mavinspect: error:") and "Traceback" not in err
    for w in words:
        assert w in err, err


def test_malformed_car_and_config_files_name_the_file(tmp_path, capsys):
    car = tmp_path / "mycar.yaml"
    car.write_text("style: sedan\nlength_m: [oops\n")
    assert main(["sim", "snapshot", "--car", str(car), "--pose", "-6,0,-1.5,0", "--out", "x.png"]) == 2
    assert str(car) in capsys.readouterr().err
    cfg = tmp_path / "sim.yaml"
    cfg.write_text("camera:\n  tilt_deg: 200\n")
    assert main(["sim", "snapshot", "--config", str(cfg), "--pose", "-6,0,-1.5,0", "--out", "x.png"]) == 2
    err = capsys.readouterr().err
    assert str(cfg) in err and "camera.tilt_deg" in err


def test_snapshot_writes_a_png(tmp_path):
    out = tmp_path / "snap.png"
    assert main(["sim", "snapshot", "--car", "van_a", "--pose", "6,2,-1.5,200", "--out", str(out),
                 "--overlay"]) == 0
    img = cv2.imread(str(out))
    assert img is not None and img.shape == (480, 640, 3)


def test_ports_in_use_are_named(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as tcp:
        tcp.bind(("127.0.0.1", 0))
        tcp.listen()
        port = tcp.getsockname()[1]
        r = run_cli("sim", "serve", "--config", str(write_local_ports_config(tmp_path)),
                    "--video-port", str(port), "--duration", "1")
    assert r.returncode == 2 and str(port) in r.stderr and "Traceback" not in r.stderr, r.stderr
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        udp.bind(("0.0.0.0", 0))
        port = udp.getsockname()[1]
        r = run_cli("sim", "serve", "--config", str(write_local_ports_config(tmp_path, offboard_local_port=port)),
                    "--video-port", "0", "--duration", "1")
    assert r.returncode == 2 and str(port) in r.stderr and "Traceback" not in r.stderr, r.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sim_serve_speaks_mavlink_streams_video_and_stops_on_signal(tmp_path, sig):
    gcs_port, api_port = free_port(), free_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "sim", "serve", "--car", "suv_a", "--start", "-8,1,10",
         "--config", str(write_local_ports_config(tmp_path)), "--gcs-port", str(gcs_port),
         "--mavlink-port", str(api_port), "--video-port", "0", "--events", str(tmp_path / "ev.jsonl")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        url = None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            assert line, "sim serve exited early"
            if "MJPEG" in line:
                url = line.split()[-1]
            if "Ctrl-C" in line:
                break
        assert url and url.startswith("http://127.0.0.1:")
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert hb is not None and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        assert hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
        cap = cv2.VideoCapture(url, cv2.CAP_FFMPEG)
        ok, frame = cap.read()
        cap.release()
        assert ok and frame.shape == (480, 640, 3) and frame.std() > 5  # a real picture, not a blank
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
        gcs.close()
    assert proc.returncode == 0, out
    assert "stopped at t=" in out
