#!/usr/bin/env python3
"""Rapier plant against MuJoCo on the same work (issues 4 and 17): the paper loop's torques and
pushes, recorded on the exact reference plant, replayed open loop into each simulator for 5 s at
1 ms communication steps; error against the reference state at every communication point, and
cost. MuJoCo's Euler and RK4 and the Rapier plant are measured in one run, so their costs compare;
then each is set against the others at equal accuracy and at equal cost.

    python3 -m venv /tmp/venv-mj && /tmp/venv-mj/bin/pip install mujoco numpy
    python python/bench/mujoco_compare.py [--baseline DIR]

The torques and the Rapier figures come from `cargo run --release --example replay`
(examples/replay.rs). `--baseline DIR` adds the rows of the Rapier plant of another checkout (say
the parent commit's, exported to DIR), measured in the same run, at its own default substeps. The
arm maps exactly onto MuJoCo as two hinges in series per joint, both in
the link's body about the same axis: a motor hinge with `armature` = I_M (its angle is theta_m),
then a deflection hinge with `stiffness` = K (its angle is theta - theta_m, so the spring torque is
K (theta_m - theta)); the link's inertia then sees theta = motor + deflection, the armature only the
motor angle, which is the reduced model of paper eq. 1-2 (docs/control-law.md). u drives the motor
hinges; the push F_ext is two site actuators at the tip measured in a world-fixed reference site (a
force along world x and y). The arm parameters are the defaults of ArmParams::default().
"""

import argparse
import csv
import math
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time

import mujoco
import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[2]
H = 1e-3

# docs/control-law.md defaults (src/model/mod.rs, ArmParams::default).
L = (0.343, 0.267)
M = (0.8, 0.3)
LC = (0.17, 0.13)
I = (M[0] * L[0] ** 2 / 12, M[1] * L[1] ** 2 / 12)
M_ELBOW, M_TIP = 1.5, 0.25
K = (9.0, 4.0)
I_M = (0.0635, 0.0030)
THETA_0 = (0.0, math.pi / 2)


def cargo_example(*args, repo=REPO):
    done = subprocess.run(
        ["cargo", "run", "--release", "--quiet", "--example", "replay", "--", *args],
        cwd=repo, capture_output=True, text=True, check=False,
    )
    if done.returncode != 0:
        sys.exit(done.stderr)
    return done.stdout


def body_inertial(parts):
    """Mass, centre along x and inertia about it of rods/point masses (mass, x, own inertia)."""
    m = sum(p[0] for p in parts)
    c = sum(p[0] * p[1] for p in parts) / m
    i = sum(ii + mi * (xi - c) ** 2 for mi, xi, ii in parts)
    return m, c, i


def model_xml(timestep, integrator):
    m1, c1, i1 = body_inertial([(M[0], LC[0], I[0]), (M_ELBOW, L[0], 0.0)])
    m2, c2, i2 = body_inertial([(M[1], LC[1], I[1]), (M_TIP, L[1], 0.0)])
    # Only izz matters (every hinge is about z); the others just satisfy MuJoCo's checks.
    return f"""
<mujoco model="flexjoint arm">
  <option timestep="{timestep!r}" integrator="{integrator}" gravity="0 0 0"/>
  <worldbody>
    <site name="origin" pos="0 0 0"/>
    <body name="link1">
      <joint name="motor1" type="hinge" axis="0 0 1" armature="{I_M[0]!r}"/>
      <joint name="deflection1" type="hinge" axis="0 0 1" stiffness="{K[0]!r}"/>
      <inertial pos="{c1!r} 0 0" mass="{m1!r}" diaginertia="{i1!r} {i1!r} {i1!r}"/>
      <body name="link2" pos="{L[0]!r} 0 0">
        <joint name="motor2" type="hinge" axis="0 0 1" armature="{I_M[1]!r}"/>
        <joint name="deflection2" type="hinge" axis="0 0 1" stiffness="{K[1]!r}"/>
        <inertial pos="{c2!r} 0 0" mass="{m2!r}" diaginertia="{i2!r} {i2!r} {i2!r}"/>
        <site name="tip" pos="{L[1]!r} 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="motor1"/>
    <motor joint="motor2"/>
    <general site="tip" refsite="origin" gear="1 0 0 0 0 0"/>
    <general site="tip" refsite="origin" gear="0 1 0 0 0 0"/>
  </actuator>
</mujoco>
"""


def replay_mujoco(rows, timestep, integrator):
    model = mujoco.MjModel.from_xml_string(model_xml(timestep, integrator))
    data = mujoco.MjData(model)
    # qpos: motor1, deflection1, motor2, deflection2; springs relaxed at 0.
    data.qpos[:] = [THETA_0[0], 0.0, THETA_0[1], 0.0]
    mujoco.mj_forward(model, data)
    nstep = int(round(H / timestep))
    err = np.zeros(3)
    times = []
    for r in rows:
        qp, qv = data.qpos, data.qvel
        theta = np.array([qp[0] + qp[1], qp[2] + qp[3]])
        dtheta = np.array([qv[0] + qv[1], qv[2] + qv[3]])
        deflection = -np.array([qp[1], qp[3]])
        ref_theta = r[5:7]
        ref_defl = r[9:11] - r[5:7]
        err = np.maximum(err, [np.abs(theta - ref_theta).max(),
                               np.abs(deflection - ref_defl).max(),
                               np.abs(dtheta - r[7:9]).max()])
        data.ctrl[:] = r[1:5]
        t0 = time.perf_counter()
        mujoco.mj_step(model, data, nstep=nstep)
        times.append(time.perf_counter() - t0)
    return err, undisturbed_mean(times) * 1e6


def undisturbed_mean(times):
    """The mean over the 1 ms steps a busy machine did not interrupt, as the Rust replays measure
    it (src/plant/replay.rs, `undisturbed_mean`): a step slower than 5 times the median is left
    out."""
    t = np.sort(np.asarray(times))
    median = t[len(t) // 2]
    return float(t[t <= 5.0 * median].mean())


def rapier_rows(repo, substeps, label):
    out = cargo_example("rapier", *map(str, substeps), repo=repo)
    rows = []
    for line in out.splitlines()[1:]:
        n, e1, e2, e3, cost = line.split(",")
        rows.append((f"{label} {n} substeps", np.array([float(e1), float(e2), float(e3)]),
                     float(cost)))
    return rows


def loglog(x, y, at):
    """y at x = at on the log-log line through the two points nearest in x (extrapolated beyond
    the ends: MuJoCo's errors are a power of its step)."""
    lx, ly = np.log(x), np.log(y)
    order = np.argsort(lx)
    lx, ly = lx[order], ly[order]
    i = int(np.clip(np.searchsorted(lx, math.log(at)), 1, len(lx) - 1))
    slope = (ly[i] - ly[i - 1]) / (lx[i] - lx[i - 1])
    return math.exp(ly[i - 1] + slope * (math.log(at) - lx[i - 1]))


def machine():
    cpu = "unknown CPU"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{cpu}, {os.cpu_count()} cores, {platform.system()}, load {load:.2f}; mujoco {mujoco.__version__}"


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--baseline", type=pathlib.Path,
                        help="another checkout whose Rapier plant is measured in the same run")
    args = parser.parse_args()
    print(machine())
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "torques.csv"
        cargo_example("torques", str(path))
        with open(path) as f:
            reader = csv.reader(f)
            next(reader)
            rows = np.array([[float(x) for x in row] for row in reader])

    # Build everything before timing anything.
    default = int(cargo_example("default-substeps"))
    if args.baseline:
        base_default = int(cargo_example("default-substeps", repo=args.baseline))

    steps = {"Euler": (1e-3, 5e-4, 2e-4, 1e-4, 5e-5, 2e-5), "RK4": (1e-3, 5e-4, 2.5e-4)}
    mujoco_rows = []
    for integrator, dts in steps.items():
        for dt in dts:
            best = None
            for _ in range(5):
                err, cost = replay_mujoco(rows, dt, integrator)
                if best is None or cost < best[1]:
                    best = (err, cost)
            mujoco_rows.append((integrator, dt, *best))
    results = [(f"MuJoCo {i} {dt * 1e3:g} ms", err, cost) for i, dt, err, cost in mujoco_rows]
    sweep = sorted({1, 2, 4, default})
    rapier = rapier_rows(REPO, sweep, "Rapier plant")
    results += rapier
    if args.baseline:
        results += rapier_rows(args.baseline, [base_default], "Rapier plant, baseline,")

    print("\nreplay of the paper loop's torques (5 s, 1 ms steps) against the exact reference;"
          " cost: the mean 1 ms step over the steps the machine did not interrupt, best of 5")
    print(f"{'simulator':38} {'max|Δθ| rad':>12} {'max|Δ(θM−θ)|':>13} {'max|Δθ̇| rad/s':>14}"
          f" {'µs / 1 ms':>10} {'× real time':>11}")
    for name, err, cost in results:
        print(f"{name:38} {err[0]:12.3e} {err[1]:13.3e} {err[2]:14.3e} {cost:10.2f}"
              f" {1e3 / cost:11.1f}")

    name_r, err_r, cost_r = next(r for r in rapier if r[0] == f"Rapier plant {default} substeps")
    print(f"\n{name_r} (the default): max |Δθ| {err_r[0]:.2e} rad at {cost_r:.1f} µs per 1 ms")
    for integrator in steps:
        runs = [(cost, err[0]) for i, _, err, cost in mujoco_rows if i == integrator]
        costs = np.array([c for c, _ in runs])
        errs = np.array([e for _, e in runs])
        coarsest = int(np.argmax(errs))
        # MuJoCo steps at most once per 1 ms communication step: its coarsest run is its
        # cheapest, and reaches any error above its own.
        if err_r[0] >= errs[coarsest]:
            accuracy = (f"its 1 ms step is already as accurate ({errs[coarsest]:.2e} rad) at"
                        f" {costs[coarsest]:.1f} µs")
            at_accuracy = costs[coarsest]
        else:
            at_accuracy = loglog(errs, costs, err_r[0])
            extrapolated = "" if errs.min() <= err_r[0] else ", extrapolated on its order"
            accuracy = f"about {at_accuracy:.4g} µs{extrapolated}"
        if cost_r <= costs[coarsest]:
            cost = (f"its cheapest run (1 ms steps) costs {costs[coarsest]:.1f} µs for"
                    f" {errs[coarsest]:.2e} rad")
        else:
            at_cost = loglog(costs, errs, cost_r)
            cost = f"about {at_cost:.2e} rad (Rapier / MuJoCo error {err_r[0] / at_cost:.3g})"
        print(f"  MuJoCo {integrator:5}: at equal accuracy {accuracy}"
              f" (Rapier / MuJoCo cost {cost_r / at_accuracy:.3g}); at equal cost {cost}")

if __name__ == "__main__":
    main()
