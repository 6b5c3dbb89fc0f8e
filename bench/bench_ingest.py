"""Benchmark of identification from ROS 2 bags: read and fit time, and memory while streaming.

Prints, in one run, with baselines measured in the same process:

1. a ``--minutes`` (default 10) 6-DOF bag (rosbags writer, MCAP storage; Odometry 10 Hz,
   Imu 50 Hz, a custom fin message 20 Hz, 2 ms jitter): the time to read its mapped
   channels and the time to fit the 30 parameters (multi-rate, first call with compile),
   against the baseline of the uniform-grid estimator
   (:func:`auv_excite.identification.estimation.estimate`) on the same inputs at 20 Hz with
   every output at every sample;
2. a bag of ``--large-mb`` (default 256; ``--large-mb 1024`` for 1 GB) whose bulk is
   camera images on a topic the map does not read: the peak of Python's traced memory
   (``tracemalloc``) while its mapped channels are streamed, against the peak of reading a
   bag with the same mapped messages and no images (ratio about 1: memory does not grow
   with the log, only with the samples kept).

    python bench/bench_ingest.py [--minutes 10] [--large-mb 256] [--keep DIR]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from auv_excite.identification.estimation import estimate
from auv_excite.identification.multirate import (
    MultiRateData,
    estimate_multirate,
    event_grid,
    simulate_events,
)
from auv_excite.ingest.frames import quaternion_from_euler, quaternion_from_ned_frd
from auv_excite.ingest.mapping import loads_map
from auv_excite.ingest.series import read_series
from auv_excite.models.simulation import simulate
from auv_excite.signals import random_aprbs, time_grid

FIN_TYPE = "auv_msgs/msg/FinState"
FIN_MSG = "std_msgs/Header header\nfloat64[4] angles_deg\nfloat64 thrust_n\n"
#: The 6-DOF map that docs/ROS2_LOGS.md shows (IMU 0.3 m ahead, 0.05 m above the origin).
MAP = (Path(__file__).resolve().parents[1] / "docs" / "maps" / "6dof.toml").read_text()
T0 = 1_700_000_000_000_000_000
_ODOM = ("u", "v", "w", "phi", "theta", "psi")  # from Odometry; the rest from the IMU
#: Noise std per output [SI]: DVL-grade velocity, gyro, AHRS attitude, accelerometer.
SIGMA = {
    **dict.fromkeys(("u", "v", "w"), 0.005),
    **dict.fromkeys(("p", "q", "r", "phi", "theta", "psi"), 0.002),
    **dict.fromkeys(("f_x", "f_y", "f_z"), 0.02),
}


def _typestore():
    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg(FIN_MSG, FIN_TYPE))
    return ts


def _trial(model, minutes: float, rng):
    """Inputs at 20 Hz, outputs at their stamps (truth: the multi-rate RK4, 5 ms steps)."""
    T = 60.0 * minutes
    t_fin = np.arange(int(T / 0.05)) * 0.05
    lo, hi = model.input_lower, model.input_upper
    u = random_aprbs(time_grid(T, 0.05), lo, hi, 1.0, rng=rng)
    u[:20] = model.u0
    jit = lambda n, p: np.sort(np.arange(n) * p + rng.uniform(-2e-3, 2e-3, n)).clip(0.0)  # noqa: E731
    t_odom, t_imu = jit(int(T / 0.1), 0.1), jit(int(T / 0.02), 0.02)
    names = model.output_names
    times = tuple(t_odom if n in _ODOM else t_imu for n in names)
    data = MultiRateData(model.input_names, (t_fin,) * 5, tuple(u.T), names, times,
                         tuple(np.zeros(t.size) for t in times))  # fmt: skip
    grid = event_grid(model, data, max_step=0.005)
    y = simulate_events(model, grid)
    out = {}
    for c, n in enumerate(grid.output_names):
        sel = grid.obs_channel == c
        out[n] = y[sel] + rng.normal(0.0, SIGMA[n], sel.sum())
    return t_fin, u, t_odom, t_imu, out


def _write(path, ts, t_fin, u, t_odom, t_imu, out, image_bytes: int = 0, image_hz: float = 0.0):
    T = ts.types
    Time, Header, V3, Q = (T[k] for k in ("builtin_interfaces/msg/Time", "std_msgs/msg/Header",
                                          "geometry_msgs/msg/Vector3",
                                          "geometry_msgs/msg/Quaternion"))  # fmt: skip

    def hdr(s):
        ns = T0 + int(round(s * 1e9))
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="base_link")

    def vec(a, b, c):
        return V3(x=float(a), y=float(b), z=float(c))

    rows = []
    for i, t in enumerate(t_fin):
        msg = T[FIN_TYPE](header=hdr(t), angles_deg=np.rad2deg(u[i, :4]), thrust_n=float(u[i, 4]))
        rows.append((t, "/fins/state", FIN_TYPE, msg))
    z9, z36 = np.zeros(9), np.zeros(36)
    for i, t in enumerate(t_odom):
        e = [out["phi"][i], out["theta"][i], out["psi"][i]]
        q = quaternion_from_ned_frd(quaternion_from_euler(e), "enu")
        pose = T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                orientation=Q(x=q[0], y=q[1], z=q[2], w=q[3])), covariance=z36)  # fmt: skip
        tw = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                linear=vec(out["u"][i], -out["v"][i], -out["w"][i]), angular=vec(0, 0, 0)),
            covariance=z36)  # fmt: skip
        msg = T["nav_msgs/msg/Odometry"](header=hdr(t), child_frame_id="base_link", pose=pose,
                                         twist=tw)  # fmt: skip
        rows.append((t, "/odom", "nav_msgs/msg/Odometry", msg))
    for i, t in enumerate(t_imu):
        msg = T["sensor_msgs/msg/Imu"](
            header=hdr(t), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=z9,
            angular_velocity=vec(out["p"][i], -out["q"][i], -out["r"][i]),
            angular_velocity_covariance=z9,
            linear_acceleration=vec(out["f_x"][i], -out["f_y"][i], -out["f_z"][i]),
            linear_acceleration_covariance=z9,
        )  # fmt: skip
        rows.append((t, "/imu/data", "sensor_msgs/msg/Imu", msg))
    if image_bytes:
        blob = np.zeros(image_bytes, dtype=np.uint8)
        img = T["sensor_msgs/msg/Image"](header=hdr(0.0), height=1, width=image_bytes,
                                         encoding="mono8", is_bigendian=0, step=image_bytes,
                                         data=blob)  # fmt: skip
        raw_img = ts.serialize_cdr(img, "sensor_msgs/msg/Image")
        n = int(t_fin[-1] * image_hz)
        rows.extend((k / image_hz, "/camera/image", "raw", raw_img) for k in range(n))
    rows.sort(key=lambda r: r[0])
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for t, topic, msgtype, msg in rows:
            if topic not in conns:
                kind = "sensor_msgs/msg/Image" if msgtype == "raw" else msgtype
                conns[topic] = w.add_connection(topic, kind, typestore=ts)
            data = msg if msgtype == "raw" else ts.serialize_cdr(msg, msgtype)
            w.write(conns[topic], T0 + int(round((t + 0.005) * 1e9)), data)
    return path


def _size_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 2**20


def _peak_mb(fn) -> tuple[float, object]:
    tracemalloc.start()
    out = fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20, out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the 6-DOF bag [min]")
    ap.add_argument("--large-mb", type=float, default=256.0, help="size of the large bag [MiB]")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--keep", default=None, help="write the bags here and keep them")
    args = ap.parse_args(argv)
    folder = Path(args.keep or tempfile.mkdtemp(prefix="bench_ingest_"))
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    log_map = loads_map(MAP)
    model = log_map.build_model()
    ts = _typestore()
    try:
        t0 = time.perf_counter()
        t_fin, u, t_odom, t_imu, out = _trial(model, args.minutes, rng)
        bag = _write(folder / "sixdof", ts, t_fin, u, t_odom, t_imu, out)
        print(f"{args.minutes:g}-minute 6-DOF bag: {_size_mb(bag):.1f} MiB, made in "
              f"{time.perf_counter() - t0:.1f} s")  # fmt: skip
        t0 = time.perf_counter()
        series = read_series(bag, log_map)
        t_read = time.perf_counter() - t0
        n = sum(s.values.size for s in series.outputs)
        t0 = time.perf_counter()
        res = estimate_multirate(model, series.to_data())
        t_fit = time.perf_counter() - t0
        print(f"  read mapped channels: {t_read:.2f} s ({sum(series.messages.values())} messages)")
        print(
            f"  multi-rate fit (30 parameters, {n} samples, with compile): {t_fit:.1f} s, "
            f"{res.nfev} evaluations, converged {res.converged}"
        )
        # baseline: the grid estimator, same inputs at 20 Hz, every output at every sample
        y = simulate(model, u, 0.05).y
        z = y + rng.normal(0.0, [SIGMA[k] for k in model.output_names], y.shape)
        t0 = time.perf_counter()
        base = estimate(model, u, z, 0.05)
        t_base = time.perf_counter() - t0
        print(
            f"  baseline grid fit ({y.size} samples at 20 Hz, with compile): {t_base:.1f} s, "
            f"converged {base.converged}; ratio multi-rate / grid = {t_fit / t_base:.2f}"
        )
        print(f"  read + fit: {t_read + t_fit:.1f} s")

        # memory while streaming: a small bag with the same mapped messages, then a large one
        short = min(args.minutes, 2.0)
        k_f, k_o, k_i = (int(60 * short / p) for p in (0.05, 0.1, 0.02))
        parts = (t_fin[:k_f], u[:k_f], t_odom[:k_o], t_imu[:k_i],
                 {n: v[: (k_o if n in _ODOM else k_i)] for n, v in out.items()})  # fmt: skip
        small = _write(folder / "small", ts, *parts)
        image = 1 << 20
        hz = args.large_mb / (60 * short)
        large = _write(folder / "large", ts, *parts, image_bytes=image, image_hz=hz)
        peak_small, _ = _peak_mb(lambda: read_series(small, log_map))
        peak_large, s_large = _peak_mb(lambda: read_series(large, log_map))
        print(f"large bag: {_size_mb(large):.0f} MiB ({_size_mb(small):.1f} MiB of it mapped "
              f"messages, the rest 1 MiB images on an unmapped topic)")  # fmt: skip
        print(
            f"  peak traced memory while streaming: {peak_large:.1f} MiB; baseline (the "
            f"mapped messages alone): {peak_small:.1f} MiB; ratio {peak_large / peak_small:.2f}"
        )
        print(f"  ratio peak / bag size: {peak_large / _size_mb(large):.4f}")
        del s_large
    finally:
        if not args.keep:
            shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
