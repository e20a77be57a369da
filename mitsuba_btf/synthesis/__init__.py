"""BTF synthesis (paper Sec. 6): template-guided block copy from real sample images.

Modules, one concern each:

- :mod:`.blockcopy` — Sec. 6.1, the local appearance preserving block copy
  (equalization, Harris priorities, batched multi-size block matching with a
  k-d tree, non-overlapping blocks, hole filling), with its per-pixel loops
  compiled in :mod:`.blockcopy_kernels`;
- :mod:`.reference` — Sec. 6.2, nearest references (Eq. 6/7) and the
  three-step warp;
- :mod:`.blend` — Sec. 6.3, several references per image (Eq. 8, or
  quadrilinear on regular sample grids) and :func:`synthesize_image`;
- :mod:`.template` — the gray Mitsuba templates;
- :mod:`.gloss` — a specular lobe fitted to the samples on the recovered
  relief, so that templates of glossy materials show where highlights fall;
- :mod:`.coherent` — the alternative ``method="coherent"``: every setting read
  through the geometry-synthesis coordinate map, relit by template ratios
  (a low-rank, compressible BTF);
- :mod:`.layout` — the layout rule: where the output's texels lie on the
  sample images, each read at its own sample point, relit per pixel;
- :mod:`.options` — :class:`SynthesisOptions`, the validated options of a
  synthesis, each with its default, checked by parameter name;
- :mod:`.config` — :class:`SynthesisConfig`, the options resolved against the
  inputs, and the BTF header's record of them;
- :mod:`.gains` — the block copy's relighting gains from the templates;
- :mod:`.synthesizer` — :class:`Synthesizer`, one configuration's images, and
  the task factory of the workers;
- :mod:`.driver` — :func:`synthesize_btf`, the driver over a list of settings
  writing a resumable BTF file;
- :mod:`.baselines` — what the paper compares against (Fig. 4: independent
  2-D texture synthesis per image);

The Fig. 5 (stages) and Fig. 8 (one view, many lights) plates are drawn by
:mod:`mitsuba_btf.report.plates`.
"""

from .blend import ImageResult, quadrilinear_choices, synthesize_image
from .blockcopy import BlockCopyParams, BlockCopyResult, ReferenceIndex, block_copy
from .gloss import GlossLobe, fit_gloss, fit_gloss_to_recovery
from .config import SynthesisConfig
from .driver import synthesize_btf
from .options import DEFAULT_CALIBRATION, DEFAULT_REFS, SynthesisOptions
from .reference import ReferenceChoice, WarpedReference, choose_references, warp_reference
from .synthesizer import Synthesizer
from .template import TemplateRenderer

__all__ = ["synthesize_btf", "synthesize_image", "block_copy", "BlockCopyParams", "BlockCopyResult",
           "ReferenceIndex", "choose_references", "warp_reference", "ReferenceChoice", "WarpedReference",
           "quadrilinear_choices", "ImageResult", "TemplateRenderer", "SynthesisConfig", "SynthesisOptions", "Synthesizer",
           "GlossLobe", "fit_gloss", "fit_gloss_to_recovery", "DEFAULT_CALIBRATION", "DEFAULT_REFS"]
