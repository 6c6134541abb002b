"""Study: the reference epoch's search under a pose error, its cost, and defocus.

1. Every qtt camera stands turned by ``--pose-deg`` (random axis) and moved by
   ``--centre-mm`` (random direction) from its description; the reference epoch is
   measured with the search (default uncertainties) and without it (windows at the
   designed images, the old path). Counts: visible targets (reference targets
   included) labelled with the right blob (< 1 px from the truth centroid), flagged,
   wrongly labelled.
2. Seconds per stage of ``target_displacements`` on one reference + epoch pair
   (no pose error, so both paths read every target), with and without the search:
   medians of ``--repeats``.
3. Centroid sigma against defocus: a qtt drift reference (3 mm at 4 m, 90 mm lens)
   rendered sharp and at f/8, f/5.6, f/4 focused at 40 m, one exposure each of
   ``--draws`` noise draws: reported sigma, scatter and bias per axis, with the
   peak held at 3000 DN (a brighter dot) and with the flux held (the same dot).

Prints one JSON object. Usage (from the repository root, ~2-4 min on 2 cores)::

    .venv/bin/python scripts/study_reference_search.py --exposures 8 --repeats 3
"""

import argparse
import json
import math
import statistics
import time

import numpy as np
from scipy.spatial.transform import Rotation

from dishsurf.camera.model import Camera, Pose
from dishsurf.io.epoch import epoch_in_memory
from dishsurf.photogrammetry.centroid import TargetFlag, measure_targets
from dishsurf.photogrammetry.epoch import _image_px, _window_px, target_displacements
from dishsurf.photogrammetry.find import find_targets
from dishsurf.photogrammetry.frames import RoiFrames
from dishsurf.simulate.frames import SensorNoise, render_camera, render_epoch
from dishsurf.telescope import load_telescope


def _as_built(tel, pose_deg, centre_m, rng):
    out = {}
    for mc in tel.cameras_mounted:
        cam = mc.camera
        a, c = rng.normal(size=3), rng.normal(size=3)
        turn = Rotation.from_rotvec(a / np.linalg.norm(a) * math.radians(pose_deg))
        pose = Pose(cam.pose.rotation * turn, cam.pose.centre_m + centre_m * c / np.linalg.norm(c))
        out[mc.id] = Camera(cam.intrinsics, pose, id=cam.id)
    return out


def _points(tel, mc):
    tt, rt = tel.target_table, tel.reference_table
    refs = tel.references_seen(mc)
    xyz = np.vstack([tt.xyz_m[mc.targets], rt.xyz_m[refs]])
    names = [tt.ids[i] for i in mc.targets] + [rt.ids[j] for j in refs]
    sizes = np.concatenate(
        [
            _image_px(tel, mc, xyz[: len(mc.targets)], tel.targets.diameter_m),
            _image_px(tel, mc, xyz[len(mc.targets) :], rt.diameter_m[refs]),
        ]
    )
    return xyz, names, sizes


def labelling(tel, args):
    rng = np.random.default_rng(args.seed)
    built = _as_built(tel, args.pose_deg, args.centre_mm * 1e-3, rng)
    ref = render_epoch(tel, exposures=args.exposures, as_built=built, rng=rng)
    truth = {(t.camera_id, t.target_id): t for t in ref.images if t.on_sensor}
    out = {"search": dict.fromkeys(("visible", "right", "flagged", "wrong"), 0)}
    out["designed_windows"] = dict.fromkeys(("visible", "right", "lost_or_wrong"), 0)
    for mc in tel.cameras_mounted:
        xyz, names, sizes = _points(tel, mc)
        src = ref.frames[mc.id]
        sat = mc.spec.full_well_e / mc.spec.gain_e_per_dn
        found = find_targets(src, mc.camera, xyz, size_px=sizes)
        window = _window_px(tel, mc, mc.targets, xyz[: len(mc.targets)], sizes_px=sizes)
        old = measure_targets(src, mc.camera.project(xyz), window_px=window, saturation_dn=sat)
        for k, name in enumerate(names):
            t = truth.get((mc.id, name))
            if t is None:
                continue
            true_uv = np.array(t.centroid_px)
            s, o = out["search"], out["designed_windows"]
            s["visible"] += 1
            o["visible"] += 1
            if not found.matched[k]:
                s["flagged"] += 1
            elif np.hypot(*(found.uv_px[k] - true_uv)) < 1.0:
                s["right"] += 1
            else:
                s["wrong"] += 1
            good = (old.flags[k] & ~int(TargetFlag.DROPPED_EXPOSURES)) == 0
            miss = np.hypot(old.u_px[k] - true_uv[0], old.v_px[k] - true_uv[1])
            if good and miss < 1.0:
                o["right"] += 1
            else:
                o["lost_or_wrong"] += 1
    return out


def timings(tel, args):
    rng = np.random.default_rng(args.seed + 1)
    ref = render_epoch(tel, exposures=args.exposures, rng=rng)
    disp = 2e-4 * tel.target_table.normals
    ep = render_epoch(tel, displacement_m=disp, exposures=args.exposures, plan=ref.plan, rng=rng)
    reference = epoch_in_memory(tel.name, ref.frames)
    epoch = epoch_in_memory(tel.name, ep.frames)
    out = {}
    for label, kw in (
        ("search", {}),
        ("designed_windows", {"pose_uncertainty_deg": 0.0, "centre_uncertainty_m": 0.0}),
    ):
        runs = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            res = target_displacements(tel, reference, epoch, **kw)
            runs.append({**res.timings_s, "wall_s": time.perf_counter() - t})
            n_ok = sum(r.ok for r in res.rows)
        out[label] = {k: round(statistics.median(r[k] for r in runs), 3) for k in runs[0]}
        out[label]["readings_ok"] = n_ok
        out[label]["readings"] = len(res.rows)
    return out


def _draws(tel, mc, args, *, f_number, plan):
    cam = mc.camera
    rt = tel.reference_table
    p = rt.xyz_m[tel.references_seen(mc)[:1]]
    frames, images, plan = render_camera(
        cam, p, cam.pose.centre_m - p, rt.diameter_m[0], noise=SensorNoise.from_spec(mc.spec),
        plan=plan, roi=True, roi_size_px=400, exposures=args.draws, f_number=f_number,
        focus_distance_m=40.0 if f_number else None, rng=args.seed,
    )  # fmt: skip
    im = images[0]
    window = int(max(16, 2 * math.ceil(im.diameter_px + im.blur_px) + 8))
    res = [
        measure_targets(
            RoiFrames(cam.id, frames.origins, frames.windows[:, [n]], cam.intrinsics.width_px,
                      cam.intrinsics.height_px),
            np.array([im.centroid_px]), window_px=window, saturation_dn=2e4,
            gain_e_per_dn=mc.spec.gain_e_per_dn, read_noise_e=mc.spec.read_noise_e,
        )
        for n in range(args.draws)
    ]  # fmt: skip
    good = [r for r in res if r.flags[0] == 0]
    uv = np.array([r.uv_px[0] for r in good]).reshape(-1, 2)
    sig = np.array([[r.sigma_u_px[0], r.sigma_v_px[0]] for r in good]).reshape(-1, 2)
    row = {
        "f_number": f_number,
        "blur_px": round(im.blur_px, 1),
        "image_px": round(im.diameter_px, 1),
        "peak_dn": round(float(np.median([r.peak_dn[0] for r in res])), 0),
        "flagged": len(res) - len(good),
    }
    if len(good) >= 2:
        row["sigma_px"] = np.round(sig.mean(axis=0), 4).tolist()
        row["scatter_px"] = np.round(uv.std(axis=0, ddof=1), 4).tolist()
        row["bias_px"] = np.round(uv.mean(axis=0) - im.centroid_px, 4).tolist()
    return row, plan


def defocus(tel, args):
    """Peak held (the renderer's references: made as bright as the targets, so the
    flux grows with the blurred area) and flux held (one exposure scale, the dot's)."""
    mc = tel.camera("U01C0")
    out = {"peak_held": [], "flux_held": []}
    _, sharp_plan = _draws(tel, mc, args, f_number=None, plan=None)
    for f_number in (None, 8.0, 5.6, 4.0):
        out["peak_held"].append(_draws(tel, mc, args, f_number=f_number, plan=None)[0])
        out["flux_held"].append(_draws(tel, mc, args, f_number=f_number, plan=sharp_plan)[0])
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--exposures", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--draws", type=int, default=40)
    ap.add_argument("--pose-deg", type=float, default=0.1)
    ap.add_argument("--centre-mm", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--only-defocus", action="store_true", help="Part 3 alone.")
    args = ap.parse_args()
    tel = load_telescope("qtt")
    if args.only_defocus:
        print(json.dumps({"defocus_centroid": defocus(tel, args)}, indent=1))
        return
    out = {
        "pose_error": {
            "pose_deg": args.pose_deg,
            "centre_mm": args.centre_mm,
            **labelling(tel, args),
        },
        "timings_s": timings(tel, args),
        "defocus_centroid": defocus(tel, args),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
