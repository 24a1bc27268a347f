"""Features: the Morlet filter bank, the scalogram images and planes the CNN reads.

One module per concept, each importing only those above it in this list:

- ``normalise``: :func:`zscore` and :func:`range_normalise` of windows.
- ``bank``: :class:`MorletBank`, pywt's Morlet CWT as a precomputed rfft filter bank.
- ``colour``: :func:`jet`, matplotlib's colour map in numpy.
- ``pooling``: :data:`POOLINGS`, the pooling of full-resolution maps into the image's cells, and the resizes.
- ``context``: :func:`engine_context`, the median of the other engine channels (:data:`ENGINE_CHANNELS`).
- ``fullrate``: the pulse and residual planes, made from every sample of the window.
- ``transform``: the private ``_Engine`` that makes a spec's CWT and level planes.
- ``spec``: :class:`FeatureSpec`, the recipe a model card carries, :data:`PLANES` and the presets.
- ``paper``: :func:`paper_image` and :func:`paper_images`, the paper's jet-coloured 3x224x224 images.
"""

from canmon.features.bank import MorletBank
from canmon.features.colour import jet
from canmon.features.context import ENGINE_CHANNELS, engine_context
from canmon.features.normalise import range_normalise, zscore
from canmon.features.paper import paper_image, paper_images
from canmon.features.pooling import POOLINGS
from canmon.features.spec import (
    COMPACT_SCALES,
    FEATURES_VERSION,
    PAPER_SCALES,
    PLANES,
    PRESETS,
    FeatureSpec,
    feature_spec,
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
