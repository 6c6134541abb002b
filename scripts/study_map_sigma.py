"""Study: a reference map's sigma after the measurement's best fit, against noisy maps.

``measure_epoch(reference_map_sigma_m=...)`` propagates the map's sigma (independent
per actuator) through the best fit the stroke stage removes. The truth here is the
spread of noisy maps (an uneven sigma, 10-40 um from the centre out) handed to the
stroke stage itself (:func:`~dishsurf.actuators.correction.correct_surface`) as the
measurement hands it a map: at the actuators and, through the panel model, on the
panel samples. Prints one JSON object.

Usage (from the repository root; ~1 min on generic-small)::

    PYTHONPATH=src .venv/bin/python scripts/study_map_sigma.py --draws 2000
"""

import argparse
import json

import numpy as np

from dishsurf.actuators.correction import correct_surface
from dishsurf.actuators.panels import influence_matrix
from dishsurf.pipeline import measure_epoch, panel_sample_points
from dishsurf.simulate.deformation import parse_deformation
from dishsurf.simulate.readings import simulate_targets
from dishsurf.telescope import load_telescope


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--telescope", default="generic-small")
    parser.add_argument("--draws", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    tel = load_telescope(args.telescope)
    f, radius = tel.focal_length_m, tel.optics.diameter_m / 2
    rng = np.random.default_rng(args.seed)
    change = parse_deformation(
        ["normal:rms_mm=0.3,corr_m=3"], focal_length_m=f, radius_m=radius, rng=rng
    )
    targets = simulate_targets(tel, change.displacement, rng=rng)
    act = tel.layout.actuators
    sigma = 1e-5 * (1.0 + 3.0 * act.radius_m / act.radius_m.max())  # m
    m = measure_epoch(
        tel,
        None,
        None,
        targets=targets,
        reference_map=np.zeros(len(act)),
        reference_map_sigma_m=sigma,
    )
    xy = panel_sample_points(tel.layout, per_side=2)
    xyz = np.column_stack([xy, (xy**2).sum(1) / (4.0 * f)])
    g = influence_matrix(tel.layout, f, xy)
    draws = []
    for _ in range(args.draws):
        noise = rng.normal(0.0, sigma)
        draws.append(
            correct_surface(tel, xyz, g @ noise, actuator_deviation_m=noise).actuator_deviation_m
        )
    spread = np.std(draws, axis=0, ddof=1)
    prop = m.sigma_reference_map_m

    def pooled(a, b):
        return float(np.sqrt(np.mean(a**2) / np.mean(b**2)))

    out = {
        "telescope": tel.name,
        "actuators": len(act),
        "draws": args.draws,
        "pooled_spread_over_propagated": pooled(spread, prop),
        "pooled_spread_over_stated": pooled(spread, sigma),
        "actuator_spread_over_propagated": [
            float((spread / prop).min()),
            float((spread / prop).max()),
        ],
        "actuator_propagated_over_stated": [
            float((prop / sigma).min()),
            float((prop / sigma).max()),
        ],
        "expected_scatter_per_actuator": float(1.0 / np.sqrt(2.0 * (args.draws - 1))),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
