"""Reference numbers for tests in src/eval (computed with evo 1.38.1 from PyPI).

Run: .venv/bin/pip install evo==1.38.1   (scripts/setup does not: the tests need only the numbers)
     .venv/bin/python src/eval/testdata/evo_reference.py
The same numbers come from the evo CLI, e.g.
  evo_ape tum gt.txt est.txt --align --correct_scale            (ate_sim3_rmse_m)
  evo_ape tum gt.txt est.txt --align                            (ate_se3_rmse_m)
  evo_ape tum gt.txt est.txt --align --correct_scale -r angle_deg (rot_rmse_deg)
  evo_rpe tum gt.txt est.txt --align --correct_scale --delta N --delta_unit f [-r angle_deg]
The 1 s RPE uses evo's RPE error (rpe_base) on time-based consecutive pairs, which evo's
CLI does not offer (its delta units are frames, metres, degrees, radians); the pairing
rule is the one in src/eval/traj_metrics.rs (`time_pairs`).
"""
import numpy as np
from evo.tools import file_interface
from evo.core import sync, metrics, lie_algebra as lie
import copy

D = "/work/shared/data/traj/"
EPS_S = 1e-6
OVERSHOOT = 0.5


def time_pairs(t, delta):
    ids = [0]
    for i in range(1, len(t)):
        if t[i] - t[ids[-1]] >= delta - EPS_S:
            ids.append(i)
    return [(i, j) for i, j in zip(ids, ids[1:]) if t[j] - t[i] <= delta * (1 + OVERSHOOT)]


def rmse(e):
    e = np.asarray(e)
    return float(np.sqrt(np.mean(e * e)))


def report(name, ref, est, deltas_f, delta_s):
    out = {}
    a = copy.deepcopy(est)
    r, t, s = a.align(ref, correct_scale=True)
    out["sim3_scale"] = s
    ape = metrics.APE(metrics.PoseRelation.translation_part); ape.process_data((ref, a))
    out["ate_sim3_rmse_m"] = ape.get_statistic(metrics.StatisticsType.rmse)
    aper = metrics.APE(metrics.PoseRelation.rotation_angle_deg); aper.process_data((ref, a))
    out["rot_rmse_deg"] = aper.get_statistic(metrics.StatisticsType.rmse)
    out["path_length_m"] = ref.path_length
    b = copy.deepcopy(est)
    b.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part); ape.process_data((ref, b))
    out["ate_se3_rmse_m"] = ape.get_statistic(metrics.StatisticsType.rmse)
    for d in deltas_f:
        for rel, key in [(metrics.PoseRelation.translation_part, "trans"), (metrics.PoseRelation.rotation_angle_deg, "rot")]:
            rpe = metrics.RPE(rel, d, metrics.Unit.frames, all_pairs=False)
            rpe.process_data((ref, a))
            out[f"rpe_{d}f_{key}_rmse"] = rpe.get_statistic(metrics.StatisticsType.rmse)
    if delta_s is not None:
        pairs = time_pairs(ref.timestamps, delta_s)
        E = [metrics.RPE.rpe_base(ref.poses_se3[i], ref.poses_se3[j], a.poses_se3[i], a.poses_se3[j]) for i, j in pairs]
        out["rpe_1s_pairs"] = len(pairs)
        out["rpe_1s_trans_rmse_m"] = rmse([np.linalg.norm(e[:3, 3]) for e in E])
        out["rpe_1s_rot_rmse_deg"] = rmse([abs(lie.so3_log_angle(e[:3, :3], True)) for e in E])
    out["n"] = ref.num_poses
    print(name)
    for k, v in out.items():
        print(f"  {k} = {v!r}")


ref = file_interface.read_tum_trajectory_file(D + "evo_fr2_desk_groundtruth.txt")
est = file_interface.read_tum_trajectory_file(D + "evo_fr2_desk_ORB.txt")
ref, est = sync.associate_trajectories(ref, est, max_diff=0.01)
report("fr2_desk (tum, t_max_diff 0.01)", ref, est, [1, 30], 1.0)

ref = file_interface.read_kitti_poses_file(D + "evo_KITTI_00_gt.txt")
est = file_interface.read_kitti_poses_file(D + "evo_KITTI_00_ORB.txt")
report("KITTI 00 (kitti)", ref, est, [1, 10], None)
