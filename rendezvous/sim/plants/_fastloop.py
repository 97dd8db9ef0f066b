"""The MuJoCo plant's control period, compiled: motor ticks and ``mj_step`` in one call.

The numpy loop of :meth:`rendezvous.sim.plants.mujoco.MujocoPlant.step` spends more
time in Python (the driver tick, the index reads and writes, the checks) than
MuJoCo spends in ``mj_step`` for a small team. :func:`run_period` does the same
work in compiled code: it calls the driver's compiled twin
(:func:`rendezvous.core.kernels.driver_tick`) and ``mj_step`` itself, from
``libmujoco`` (the shared library the ``mujoco`` package loaded, called through
its C symbol on the raw ``mjModel*`` / ``mjData*`` of the Python objects). Every
operation is the one the numpy loop does, in the same order, so the two paths
give bit-identical states and signals (tests/test_fast_path.py).

Robot-robot and robot-wall contact forces are summed per physics step as in the
numpy loop: the kernel reads ``ncon`` and each contact's geoms from the MjData
struct (field offsets learnt once, at import, from a probe model and checked
against the bindings' values: :func:`data_layout`) and calls ``mj_contactForce``.
Robot-robot sums go to a small open-addressing table keyed by the pair
(:func:`pair_add`), so a period costs O(contacts), never O(N^2); the period's
means come out sorted by pair, as the numpy loop sorts its dict. A period
stepped with ``record=False`` computes neither the contact forces nor the slip.

MuJoCo errors (``mju_error``: an arena overflow, say) raise a Python exception in
the bindings; inside compiled code there is no Python frame to raise into, so
such an error would end the process. The builder sizes the arena for the team
(rendezvous.sim.model), and ``fast_path=False`` on the plant runs the numpy loop.
"""

from __future__ import annotations

import ctypes
import math
import os
from pathlib import Path

import llvmlite.binding as llvm
import mujoco
import numpy as np
from numba import types
from numba.extending import intrinsic

from ...core.kernels import chassis_poses, driver_command, driver_tick, free_quat, njit

__all__ = ["run_period", "run_periods", "env_periods", "record_signals", "pose_and_slip",
           "pair_add", "pair_means", "pair_table_size", "data_layout", "libmujoco_path", "LAYOUT",
           "OK", "SIGNAL_ARGS", "RECORD_KEYS", "WARNING", "NONFINITE", "FULL"]

OK, WARNING, NONFINITE, FULL = 0, 1, 2, 3
"""Status codes of :func:`run_period` (FULL: more touching pairs than the pair table holds)."""


def libmujoco_path() -> Path:
    """The MuJoCo shared library the ``mujoco`` package loaded."""
    pkg = Path(mujoco.__file__).parent
    names = sorted(p for p in pkg.iterdir()
                   if p.name.startswith(("libmujoco.so", "libmujoco.", "mujoco.dll")))
    if not names:
        raise ImportError(f"no MuJoCo shared library in {pkg} (looked for libmujoco.so*, "
                          f"libmujoco.*.dylib, mujoco.dll)")
    return names[-1]


_LIB = str(libmujoco_path())
ctypes.CDLL(_LIB, mode=getattr(os, "RTLD_GLOBAL", 0))  # same handle as the bindings
llvm.load_library_permanently(_LIB)
_mj_step = types.ExternalFunction("mj_step", types.void(types.uintp, types.uintp))
_mj_step1 = types.ExternalFunction("mj_step1", types.void(types.uintp, types.uintp))
_mj_contact_force = types.ExternalFunction(
    "mj_contactForce", types.void(types.uintp, types.uintp, types.intc, types.uintp))


def _load(ty):
    @intrinsic
    def load(typingctx, addr):
        def codegen(context, builder, signature, args):
            ptr = builder.inttoptr(args[0], context.get_value_type(types.CPointer(ty)))
            return builder.load(ptr)

        return ty(types.uintp), codegen

    return load


_load_i32 = _load(types.int32)
_load_u64 = _load(types.uint64)

_PROBE_XML = """<mujoco><worldbody>
  <geom name="a" type="sphere" size="0.1" pos="0 0 0"/>
  <body name="b" pos="0 0 0.15"><freejoint/><geom name="b" type="sphere" size="0.1"/></body>
</worldbody></mujoco>"""


def data_layout() -> dict[str, int]:
    """Byte offsets the kernel reads, learnt from a probe model and checked.

    ``ncon`` (int) follows ``timer[mjNTIMER]`` in mjData; the ``contact`` pointer
    field is found by its value (the address of contact 0, which the bindings
    expose); mjContact's size and the offset of ``geom`` come from the bindings'
    strided views. Each is checked in two states with different contact counts.

    Raises:
      ImportError: the layout could not be learnt or checked (the plant then
        needs ``fast_path=False``).
    """
    m = mujoco.MjModel.from_xml_string(_PROBE_XML)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    base = d._address
    if d.ncon < 1:
        raise ImportError("MuJoCo layout probe: no contact in the probe model")
    timer = d.timer.duration
    off_ncon = timer.ctypes.data - base + int(mujoco.mjtTimer.mjNTIMER) * timer.strides[0]
    cstride = d.contact.geom.strides[0]
    contact0 = d.contact.dist.ctypes.data
    off_geom = d.contact.geom.ctypes.data - contact0
    # scan no further than the struct surely reaches (8 bytes per pointer field after
    # ncon, 4 per other field); two fields hold the address of contact 0: `arena`
    # (contacts sit at the arena's start) and, after it, `contact`
    from mujoco.introspect import structs

    fields = structs.STRUCTS["mjData"].fields
    names = [f.name for f in fields]
    extent = sum(8 if type(f.type).__name__ == "PointerType" else 4
                 for f in fields[names.index("ncon"):])
    nwords = extent // 8 - 1
    first = (-off_ncon) % 8  # first 8-byte aligned word after ncon
    words = np.frombuffer(ctypes.string_at(base + off_ncon + first, 8 * nwords), dtype=np.uint64)
    hits = np.flatnonzero(words == np.uint64(contact0))
    if len(hits) == 0:
        raise ImportError("MuJoCo layout probe: the contact pointer was not found in mjData")
    off_contact = off_ncon + first + 8 * int(hits[-1])  # the field after `arena`
    layout = {"ncon": off_ncon, "contact": off_contact, "contact_size": cstride,
              "contact_geom": off_geom}
    for pos in (0.15, 0.5, 0.12):  # contact, none, contact
        d.qpos[2] = pos
        mujoco.mj_forward(m, d)
        n = ctypes.c_int.from_address(base + off_ncon).value
        ptr = ctypes.c_uint64.from_address(base + off_contact).value
        ok = n == d.ncon and (d.ncon == 0 or (
            ptr == d.contact.dist.ctypes.data
            and ctypes.c_int.from_address(ptr + off_geom).value == d.contact.geom[0, 0]
            and ctypes.c_int.from_address(ptr + off_geom + 4).value == d.contact.geom[0, 1]))
        if not ok:
            raise ImportError(f"MuJoCo layout probe: mjData offsets {layout} do not read back "
                              f"the bindings' values (mujoco {mujoco.__version__})")
    return layout


LAYOUT = data_layout()


@njit
def _apply_patches(xpos, friction, wheel_bodies, wheel_geoms, nominal_mu, patches):
    n = wheel_bodies.shape[0]
    for i in range(n):
        for w in range(2):
            b = wheel_bodies[i, w]
            x = xpos[b, 0]
            y = xpos[b, 1]
            mu = math.inf
            for k in range(patches.shape[0]):
                dx = x - patches[k, 0]
                dy = y - patches[k, 1]
                if dx * dx + dy * dy < patches[k, 2] ** 2 and patches[k, 3] < mu:
                    mu = patches[k, 3]
            friction[wheel_geoms[i, w], 0] = mu if mu < math.inf else nominal_mu[i, w]


def pair_table_size(n: int) -> int:
    """Slots of the pair table for N robots: a power of two >= 2 (4 N + 64) (the contact
    graph of disks is planar: at most 3 N - 6 touching pairs)."""
    return 1 << int(2 * (4 * n + 64) - 1).bit_length()


@njit
def pair_add(tab_key, tab_val, used, nused, key, fn):
    """tab[key] += fn (open addressing, linear probing, key >= 0; empty slots hold -1);
    False when the table is half full."""
    mask = tab_key.shape[0] - 1
    s = (key * 2654435761) & mask
    for _ in range(tab_key.shape[0]):
        k = tab_key[s]
        if k == key:
            tab_val[s] += fn
            return True
        if k < 0:
            if 2 * nused[0] >= tab_key.shape[0]:
                return False
            tab_key[s] = key
            tab_val[s] = 0.0
            tab_val[s] += fn
            used[nused[0]] = s
            nused[0] += 1
            return True
        s = (s + 1) & mask
    return False


@njit
def pair_means(tab_key, tab_val, used, nused, n, n_sum, out_pairs, out_vals):
    """The table's pairs (i, j) = divmod(key, n), sorted, and sums / n_sum; empties the
    table. Returns the number of pairs."""
    k = nused[0]
    keys = np.empty(k, dtype=np.int64)
    for a in range(k):
        keys[a] = tab_key[used[a]]
    order = np.argsort(keys)
    for a in range(k):
        s = used[order[a]]
        out_pairs[a, 0] = tab_key[s] // n
        out_pairs[a, 1] = tab_key[s] % n
        out_vals[a] = tab_val[s] / n_sum
    for a in range(k):
        tab_key[used[a]] = -1
    nused[0] = 0
    return k


@njit
def _add_contact_forces(model_ptr, data_ptr, off_ncon, off_contact, csize, cgeom,
                        robot_of_geom, is_wall, force6, tab_key, tab_val, used, nused, wall):
    """``MujocoPlant._add_contact_forces``, compiled (same contacts, same order)."""
    ncon = _load_i32(data_ptr + off_ncon)
    if ncon <= 0:
        return True
    n = wall.shape[0]
    cbase = _load_u64(data_ptr + off_contact)
    fptr = force6.ctypes.data
    for c in range(ncon):
        a = cbase + np.uint64(c * csize + cgeom)
        g1 = _load_i32(a)
        g2 = _load_i32(a + np.uint64(4))
        r1 = robot_of_geom[g1]
        r2 = robot_of_geom[g2]
        if max(r1, r2) < 0:
            continue
        if not ((r1 >= 0 and r2 >= 0) or is_wall[g1] or is_wall[g2]):
            continue
        _mj_contact_force(model_ptr, data_ptr, c, fptr)
        fn = abs(force6[0])
        if r1 >= 0 and r2 >= 0:
            if not pair_add(tab_key, tab_val, used, nused, min(r1, r2) * n + max(r1, r2), fn):
                return False
        else:
            wall[max(r1, r2)] += fn
    return True


@njit
def pose_and_slip(qpos, qvel, free_qpos, free_qvel, wheel_qvel, wheel_pos, rolling_radius,
                  slip_floor, pose, slip, with_slip=True):
    """``MujocoPlant.pose()`` (N, 3) and ``slip()`` (N, 2), compiled (bit-identical)."""
    chassis_poses(qpos, free_qpos, pose)
    if not with_slip:
        return
    for i in range(free_qpos.shape[0]):
        w, x, y, z = free_quat(qpos, free_qpos[i])
        h0 = 1.0 - 2.0 * (y * y + z * z)
        h1 = 2.0 * (x * y + w * z)
        h2 = 2.0 * (x * z - w * y)
        b = free_qvel[i]
        v_along = h0 * qvel[b] + h1 * qvel[b + 1] + h2 * qvel[b + 2]
        wy = qvel[b + 4]
        wz = qvel[b + 5]
        for k in range(2):
            v_c = v_along + wy * wheel_pos[i, k, 2] - wz * wheel_pos[i, k, 1]
            v_w = qvel[wheel_qvel[i, k]] * rolling_radius[i]
            scale = max(max(abs(v_w), abs(v_c)), slip_floor)
            slip[i, k] = (v_w - v_c) / scale


@njit
def run_period(cmd, record, model_ptr, data_ptr, n_ticks, steps_per_tick, qpos, qvel, ctrl,
               warning, wheel_qpos, wheel_qvel, actuators, cmd_r, cmd_track, cmd_wmax,
               saturation, state, saturated, hist, tick, prm, has_accel, any_quantized,
               all_quantized, has_cap, dt, record_sat, sat_sum, patches, xpos, friction,
               wheel_bodies, wheel_geoms, nominal_mu, angle, speed, torque, off_ncon, off_contact,
               csize, cgeom, robot_of_geom, is_wall, force6, tab_key, tab_val, tab_used,
               tab_n, wall_sum, free_qpos, free_qvel, wheel_pos, rolling_radius, slip_floor,
               pose, slip, act, good_qpos, good_qvel, good_act, good_ctrl, pair_out, pair_vals,
               pair_k, wall_mean, sat_mean, effort):
    """One control period: the command, then ``n_ticks`` motor ticks of
    ``steps_per_tick`` physics steps, then the pose (and the recorded signals).

    Args:
      cmd: (N, 2) v (m/s), omega (rad/s), checked finite by the caller.
      record: compute the signals only :meth:`MujocoPlant.record` reports (contact
        forces, slip); False skips them.
      model_ptr, data_ptr: ``MjModel._address``, ``MjData._address``.
      qpos, qvel, ctrl, warning: views of the MjData arrays (``warning`` = its
        ``warning.number``), xpos / geom_xpos / geom_xmat of ``data``, friction of
        ``model.geom_friction``.
      wheel_qpos, wheel_qvel, actuators: (N, 2) addresses of the wheels.
      cmd_r, cmd_track, cmd_wmax, saturation: :func:`rendezvous.core.kernels.driver_command`.
      state .. dt: :meth:`rendezvous.sim.motor.MotorDriver.kernel_args`.
      record_sat, sat_sum: add the driver's saturation flags to sat_sum (N, 2) per tick
        (zeroed first).
      patches: (P, 4) floor patches x, y, radius (m), mu; P = 0: none.
      wheel_bodies, wheel_geoms, nominal_mu: (N, 2) for the patches.
      angle, speed, torque: (N, 2) scratch arrays.
      off_ncon, off_contact, csize, cgeom: :data:`LAYOUT`.
      robot_of_geom: (ngeom,) robot whose body collider a geom is, -1 if none;
        is_wall: (ngeom,) bool; force6: (6,) scratch; tab_key, tab_val, tab_used, tab_n:
        the pair table (:func:`pair_add`, emptied first and on return); wall_sum (N,):
        the robot-wall normal forces summed over the physics steps (zeroed first).
      free_qpos .. slip: :func:`pose_and_slip`.
      act: view of ``data.act``; good_qpos, good_qvel, good_act, good_ctrl: copies of
        the state, written at the end of a period that passed every check.
      pair_out, pair_vals, pair_k: the period's touching pairs (K, 2), their mean normal
        force (K,) and K (pair_k[0]); wall_mean, sat_mean: wall_sum over the physics
        steps, sat_sum over the ticks, written at the end (as the numpy loop divides them).
      effort: (N,) adds sum over the ticks of (tau_L^2 + tau_R^2) dt, N^2 m^2 s.

    Returns:
      (status, step): :data:`OK`, or :data:`WARNING` / :data:`NONFINITE` / :data:`FULL`
      with the index (from 0) of the physics step of this period after which it was seen.
    """
    driver_command(cmd, cmd_r, cmd_track, cmd_wmax, state[0], saturation)
    n = wheel_qpos.shape[0]
    sat_sum[:] = 0.0
    wall_sum[:] = 0.0
    for a in range(tab_n[0]):  # left by a period that stopped early
        tab_key[tab_used[a]] = -1
    tab_n[0] = 0
    use_patches = patches.shape[0] > 0
    step = 0
    for _ in range(n_ticks):
        for i in range(n):
            for w in range(2):
                angle[i, w] = qpos[wheel_qpos[i, w]]
                speed[i, w] = qvel[wheel_qvel[i, w]]
        driver_tick(angle, speed, state, saturated, hist, tick, prm, has_accel, any_quantized,
                    all_quantized, has_cap, dt, torque)
        for i in range(n):
            for w in range(2):
                ctrl[actuators[i, w]] = torque[i, w]
                if record_sat and saturated[i, w]:
                    sat_sum[i, w] += 1.0
            effort[i] += (torque[i, 0] * torque[i, 0] + torque[i, 1] * torque[i, 1]) * dt
        for _ in range(steps_per_tick):
            if use_patches:
                _apply_patches(xpos, friction, wheel_bodies, wheel_geoms, nominal_mu, patches)
            _mj_step(model_ptr, data_ptr)
            for k in range(warning.shape[0]):
                if warning[k] != 0:
                    return WARNING, step
            total = 0.0
            for k in range(qpos.shape[0]):
                total += qpos[k]
            vtotal = 0.0
            for k in range(qvel.shape[0]):
                vtotal += qvel[k]
            if not (math.isfinite(total) and math.isfinite(vtotal)):
                return NONFINITE, step
            if record and not _add_contact_forces(
                    model_ptr, data_ptr, off_ncon, off_contact, csize, cgeom, robot_of_geom,
                    is_wall, force6, tab_key, tab_val, tab_used, tab_n, wall_sum):
                return FULL, step
            step += 1
    pose_and_slip(qpos, qvel, free_qpos, free_qvel, wheel_qvel, wheel_pos, rolling_radius,
                  slip_floor, pose, slip, record)
    good_qpos[:] = qpos
    good_qvel[:] = qvel
    good_act[:] = act
    good_ctrl[:] = ctrl
    n_sum = n_ticks * steps_per_tick
    if record:
        pair_k[0] = pair_means(tab_key, tab_val, tab_used, tab_n, n, n_sum, pair_out, pair_vals)
    for i in range(n):
        if record:
            wall_mean[i] = wall_sum[i] / n_sum
        for w in range(2):
            sat_mean[i, w] = sat_sum[i, w] / n_ticks
    return OK, step


# ----------------------------------------------------------------------------- many worlds

SIGNAL_ARGS = ("qpos", "qvel", "ctrl", "wheel_ref", "measured_speed", "wheel_qvel", "actuators",
               "slip", "pair_out", "pair_vals", "pair_k", "wall_mean", "sat_mean", "friction",
               "wheel_geoms", "record_sat", "has_patches", "free_qpos")
"""The live arrays of :meth:`MujocoPlant.batch_args` ``signals``, in order (``pair_out``,
``pair_vals``, ``pair_k``: the period's touching pairs, as :func:`run_period` writes them)."""

RECORD_KEYS = ("wheel_ref", "wheel_speed", "wheel_speed_estimate", "torque", "slip",
               "contact_force", "wall_force", "qpos", "torque_saturated", "wheel_mu")
"""The keys of :meth:`MujocoPlant.record`, in its order (the last two are optional)."""


@njit
def record_signals(sig, r, out):
    """``MujocoPlant.record()`` after a compiled period, into row ``r`` of ``out``.

    Args:
      sig: the plant's signal arrays (:data:`SIGNAL_ARGS`).
      r: the record index.
      out: (T, ...) arrays of :data:`RECORD_KEYS`, in order (``torque_saturated`` and
        ``wheel_mu`` are written only where the plant records them).
    """
    (qpos, qvel, ctrl, wheel_ref, measured, wheel_qvel, act, slip, pair_out, pair_vals, pair_k,
     wall_mean, sat_mean, friction, wheel_geoms, record_sat, has_patches, _free) = sig
    o_ref, o_speed, o_est, o_tau, o_slip, o_pair, o_wall, o_qpos, o_sat, o_mu = out
    n = wheel_qvel.shape[0]
    for i in range(n):
        for w in range(2):
            o_ref[r, i, w] = wheel_ref[i, w]
            o_speed[r, i, w] = qvel[wheel_qvel[i, w]]
            o_est[r, i, w] = measured[i, w]
            o_tau[r, i, w] = ctrl[act[i, w]]
            o_slip[r, i, w] = slip[i, w]
            if record_sat:
                o_sat[r, i, w] = sat_mean[i, w]
            if has_patches:
                o_mu[r, i, w] = friction[wheel_geoms[i, w], 0]
        o_wall[r, i] = wall_mean[i]
        for j in range(n):
            o_pair[r, i, j] = 0.0
    for a in range(pair_k[0]):  # dense (N, N): a batch records teams of N <= 64
        i, j = pair_out[a, 0], pair_out[a, 1]
        o_pair[r, i, j] = pair_vals[a]
        o_pair[r, j, i] = pair_vals[a]
    o_qpos[r, :] = qpos


@njit(nogil=True)
def run_periods(lo, hi, rec, go, row, advance, cmds, periods, signals, records, poses, status,
                steps):
    """The plant's part of one control step for the worlds ``b`` in [lo, hi), without the
    GIL (worlds on several threads).

    Args:
      rec: (B,) bool, with ``row`` >= 0 (the record index of this step): the plant's
        record first (:func:`record_signals` of ``signals[b]`` into ``records[b]``).
      go: (B,) bool, with ``advance``: then the period (:func:`run_period` with
        ``cmds[b]`` (N, 2) and the world's arguments ``periods[b]``), its result in
        ``status[b]``, ``steps[b]``, and the new poses (``MujocoPlant.pose``) in
        ``poses[b]`` (N, 3).
      signals: per world :data:`SIGNAL_ARGS`.
    """
    for b in range(lo, hi):
        sig = signals[b]
        if row >= 0 and rec[b]:
            record_signals(sig, row, records[b])
        if advance and go[b]:
            st, s = run_period(cmds[b], True, *periods[b])
            status[b] = st
            steps[b] = s
            if st == OK:
                chassis_poses(sig[0], sig[17], poses[b])


@njit(nogil=True)
def env_periods(lo, hi, go, cmds, periods, signals, step1, poses, wheels, status, steps):
    """One control period of each world ``b`` in [lo, hi) with ``go[b]``, unrecorded, without
    the GIL: the vector environment's plant step (``MujocoPlant.step(cmd, record=False)``
    up to its book-keeping, :meth:`MujocoPlant._after_fast`).

    Args:
      go: (B,) bool. cmds: (B, N, 2) v (m/s), omega (rad/s), finite.
      periods, signals: per world :meth:`MujocoPlant.batch_args` (valid since its reset).
      step1: (B,) bool: after a period that passed, ``mj_step1`` (dm_control's
        ``legacy_step``: the position-dependent fields of the new state; the state itself
        is unchanged).
      poses: (B, N, 3), wheels: (B, N, 2) the drivers' measured wheel speeds (rad/s),
        written for the worlds whose period passed. status, steps: (B,) int,
        :func:`run_period`'s result, written.
    """
    for b in range(lo, hi):
        if not go[b]:
            continue
        per = periods[b]
        st, s = run_period(cmds[b], False, *per)
        status[b] = st
        steps[b] = s
        if st == OK:
            sig = signals[b]
            chassis_poses(sig[0], sig[17], poses[b])
            wheels[b] = sig[4]
            if step1[b]:
                _mj_step1(per[0], per[1])
