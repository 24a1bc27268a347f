"""Features: the Morlet filter bank, the scalogram images and planes the CNN reads."""

from canmon.features.core import (
    COMPACT_SCALES,
    ENGINE_CHANNELS,
    FEATURES_VERSION,
    PAPER_SCALES,
    PLANES,
    POOLINGS,
    PRESETS,
    FeatureSpec,
    MorletBank,
    engine_context,
    feature_spec,
    jet,
    paper_image,
    paper_images,
    range_normalise,
    zscore,
)

__all__ = [
    "COMPACT_SCALES",
    "ENGINE_CHANNELS",
    "FEATURES_VERSION",
    "FeatureSpec",
    "MorletBank",
    "PAPER_SCALES",
    "PLANES",
    "POOLINGS",
    "PRESETS",
    "engine_context",
    "feature_spec",
    "jet",
    "paper_image",
    "paper_images",
    "range_normalise",
    "zscore",
]
