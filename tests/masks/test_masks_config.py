"""Mask settings: every bad value is refused up front, naming the option as the command line spells it."""

from __future__ import annotations

import pytest

from sc4dgs_ns.calib.config import CalibrationConfig
from sc4dgs_ns.errors import InputError
from sc4dgs_ns.masks.config import MaskEstimatorConfig


def test_defaults_validate():
    CalibrationConfig().validate()
    assert CalibrationConfig().masks == "auto"


@pytest.mark.parametrize("field, value, flag", [
    ("flow_gap_frames", 0, "--config.masks-estimator.flow-gap-frames"),
    ("refit_exclusion_passes", -1, "--config.masks-estimator.refit-exclusion-passes"),
    ("gain_tolerance", 1.0, "--config.masks-estimator.gain-tolerance"),
    ("max_misfit_fraction", 0.0, "--config.masks-estimator.max-misfit-fraction"),
    ("calibration_rounds", 0, "--config.masks-estimator.calibration-rounds"),
    ("flow_finest_scale", -1, "--config.masks-estimator.flow-finest-scale"),
    ("flow_min_long_side_px", -1, "--config.masks-estimator.flow-min-long-side-px"),
    ("intermediate_extra_starts", -1, "--config.masks-estimator.intermediate-extra-starts"),
    ("intermediate_share_margin", 1.5, "--config.masks-estimator.intermediate-share-margin"),
    ("residual_sigmas", float("nan"), "--config.masks-estimator.residual-sigmas"),
    ("weak_fraction", 1.5, "--config.masks-estimator.weak-fraction"),
    ("max_inverse_depth_factor", 0.5, "--config.masks-estimator.max-inverse-depth-factor"),
    ("temporal_window", 3, "--config.masks-estimator.temporal-window"),
    ("boundary_band_fraction", -0.1, "--config.masks-estimator.boundary-band-fraction"),
    ("calibration_band_fraction", 0.5, "--config.masks-estimator.calibration-band-fraction"),
    ("snap_static_fraction", 1.5, "--config.masks-estimator.snap-static-fraction"),
    ("persistence_fraction", 1.5, "--config.masks-estimator.persistence-fraction"),
    ("persistence_min_median", 0.5, "--config.masks-estimator.persistence-min-median"),
    ("hold_frames", -1, "--config.masks-estimator.hold-frames"),
    ("static_region_fraction", 1.0, "--config.masks-estimator.static-region-fraction"),
    ("static_match_ratio", 0.0, "--config.masks-estimator.static-match-ratio"),
    ("hold_weak_fraction", 1.5, "--config.masks-estimator.hold-weak-fraction"),
    ("hold_weak_fraction", float("nan"), "--config.masks-estimator.hold-weak-fraction"),
    ("hold_weak_contrast", 0.5, "--config.masks-estimator.hold-weak-contrast"),
    ("static_match_window_px", 4, "--config.masks-estimator.static-match-window-px"),
    ("carry_gap_frames", 0, "--config.masks-estimator.carry-gap-frames"),
    ("gap_growth_cap", 0.5, "--config.masks-estimator.gap-growth-cap"),
    ("gap_growth_cap", float("nan"), "--config.masks-estimator.gap-growth-cap"),
    ("range_track_error_factor", -1.0, "--config.masks-estimator.range-track-error-factor"),
    ("range_track_min_views", 1, "--config.masks-estimator.range-track-min-views"),
    ("rotation_parallax_factor", 0.5, "--config.masks-estimator.rotation-parallax-factor"),
    ("depth_consistency_weight", -1.0, "--config.masks-estimator.depth-consistency-weight"),
    ("consistency_match_ratio", 0.0, "--config.masks-estimator.consistency-match-ratio"),
    ("depth_consistency_levels", -1, "--config.masks-estimator.depth-consistency-levels"),
])
def test_bad_estimator_settings_name_the_option(field, value, flag):
    config = CalibrationConfig(masks_estimator=MaskEstimatorConfig(**{field: value}))
    with pytest.raises(InputError, match=f"^{flag} "):
        config.validate()


def test_bad_mask_mode_names_the_option():
    with pytest.raises(InputError, match="^--config.masks 'sometimes': must be auto, given or none"):
        CalibrationConfig(masks="sometimes").validate()
