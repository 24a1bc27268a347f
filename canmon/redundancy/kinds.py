"""The kinds of lever residual a CNN can be trained on, named in its card and in a bundle (no numpy,
no scipy: ``canmon info`` reads them without loading the models)."""

LEVER_RESIDUAL = "canmon.lever/1"  # canmon's control-law model of the lever (canmon.redundancy.lever)
RESIDUAL_LEVER = "residual"  # no lever model: PLA predicted from the other channels like any channel
LEVER_KINDS = (LEVER_RESIDUAL, RESIDUAL_LEVER)
