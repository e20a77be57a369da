"""mitsuba-btf: synthesize Bidirectional Texture Functions from a few photographs
(Liu, Yu & Shum, SIGGRAPH 2001) and render them in Mitsuba 3.

Importing the package keeps the Mitsuba variant the user has already set;
with none set it picks one (see :mod:`mitsuba_btf.runtime`:
``MITSUBA_BTF_VARIANT``, else CUDA, else LLVM with a usable libLLVM, else
scalar with a warning).  Either way it registers the package's plugins for it.  Call
:func:`mitsuba_btf.set_variant` to switch variant; plugins are registered
again for the new one.
"""

from __future__ import annotations

from .runtime import activate_at_import, set_variant, runtime_choice, info  # noqa: F401  (runtime first: libLLVM before drjit)

__version__ = "0.1.0"

activate_at_import()

from .directions import (angles_to_vector, vector_to_angles, curet_conditions, regular_grid,  # noqa: E402
                         setting_distance, isotropic_distance)
from .errors import InputError  # noqa: E402
from .io.samples import SampleSet, load_sample_set, write_sample_set  # noqa: E402
from .io.btf import BTF  # noqa: E402
from . import plugin  # noqa: E402,F401  (registers the btf BSDF)

__all__ = ["set_variant", "runtime_choice", "info", "angles_to_vector", "vector_to_angles",
           "curet_conditions", "regular_grid", "setting_distance", "isotropic_distance",
           "InputError", "SampleSet", "load_sample_set", "write_sample_set", "BTF", "__version__"]
