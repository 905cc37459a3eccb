"""Official Ruckig (the pinned `ruckig` wheel, tools/python/requirements.txt) as an oracle for
`ruckig_cross_check.rs`: reads the smoother's Ruckig inputs as JSON on stdin and writes, per input,
the official result, duration, per-joint minimum durations, the states at the requested times and
each joint's state at its own minimum duration, as JSON on stdout. Every field the smoother sets is
passed on; the Rust side asserts that the others are at their defaults."""

import json
import sys

import ruckig

INTERFACES = {"position": ruckig.ControlInterface.Position, "velocity": ruckig.ControlInterface.Velocity}
SYNCS = {"time": ruckig.Synchronization.Time, "none": ruckig.Synchronization.No}
DISCRETIZATIONS = {
    "continuous": ruckig.DurationDiscretization.Continuous,
    "discrete": ruckig.DurationDiscretization.Discrete,
}


def solve(otg, seg):
    inp = ruckig.InputParameter(7)
    inp.control_interface = INTERFACES[seg["interface"]]
    inp.synchronization = SYNCS[seg["synchronization"]]
    inp.duration_discretization = DISCRETIZATIONS[seg["discretization"]]
    inp.current_position = seg["current_position"]
    inp.current_velocity = seg["current_velocity"]
    inp.current_acceleration = seg["current_acceleration"]
    inp.target_position = seg["target_position"]
    inp.target_velocity = seg["target_velocity"]
    inp.target_acceleration = seg["target_acceleration"]
    inp.max_velocity = seg["max_velocity"]
    inp.max_acceleration = seg["max_acceleration"]
    inp.max_jerk = seg["max_jerk"]
    if seg["minimum_duration"] is not None:
        inp.minimum_duration = seg["minimum_duration"]
    traj = ruckig.Trajectory(7)
    try:
        result = otg.calculate(inp, traj)
    except ruckig.RuckigError as e:
        return {"ok": False, "error": str(e)}
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        return {"ok": False, "error": str(result)}
    out = {"ok": True, "duration": traj.duration, "tmin": list(traj.independent_min_durations)}
    p, v, a = [], [], []
    for t in seg["times"]:
        pt, vt, at = traj.at_time(t)
        p.append(list(pt))
        v.append(list(vt))
        a.append(list(at))
    out.update(p=p, v=v, a=a)
    # Joint j's own state at its own minimum duration (what an unsynchronised joint reaches there).
    at_tmin_p, at_tmin_v, at_tmin_a = [], [], []
    for j, t in enumerate(out["tmin"]):
        pt, vt, at = traj.at_time(min(t, traj.duration))
        at_tmin_p.append(pt[j])
        at_tmin_v.append(vt[j])
        at_tmin_a.append(at[j])
    out.update(at_tmin_p=at_tmin_p, at_tmin_v=at_tmin_v, at_tmin_a=at_tmin_a)
    return out


def main():
    request = json.load(sys.stdin)
    otg = ruckig.Ruckig(7, request["delta_time_s"])
    json.dump([solve(otg, seg) for seg in request["segments"]], sys.stdout)


if __name__ == "__main__":
    main()
