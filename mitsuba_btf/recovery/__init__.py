"""Geometry recovery (paper Sec. 4): a height field and an albedo map from a few images.

The modified height-from-shading method of Liu, Yu & Shum (Eq. 5) —
Leclerc–Bobick's energy on heights with an albedo map, per-pixel outlier
weights for shadows and highlights, and edge-adaptive smoothness — plus the
two baselines it is compared against (the original Leclerc–Bobick energy and
Woodham photometric stereo with least-squares integration).

Modules: :mod:`.hfs` (energy, gradient, solve with continuation),
:mod:`.cg` (preconditioned Polak–Ribière conjugate gradients),
:mod:`.weights` (pixel classes, edge-adaptive λ), :mod:`.photometric_stereo`,
:mod:`.integrate`, :mod:`.select` (automatic image choice, input checks),
:mod:`.registration` (rectify + register, shared with the BTF stage),
:mod:`.methods` (the three methods on arrays), :mod:`.pipeline` (sample set →
result → files).
"""

from .methods import METHODS, Fit, HFSParams, fit
from .from_samples import RecoveryResult, choose_images, recover, recover_to_folder, write_result
from .registration import Registered, parallax_offsets, rectify_and_register, undo_parallax

__all__ = ["recover", "recover_to_folder", "write_result", "RecoveryResult", "choose_images", "HFSParams",
           "fit", "Fit", "METHODS", "rectify_and_register", "Registered", "parallax_offsets", "undo_parallax"]
