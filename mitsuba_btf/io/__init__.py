"""File formats: images, sample sets, settings lists, BTF files and the Bonn UBO interchange."""

from .images import read_image, write_image, write_png, to_gray
from .samples import SampleSet, load_sample_set, write_sample_set
from .btf import BTF, btf_info

__all__ = ["read_image", "write_image", "write_png", "to_gray",
           "SampleSet", "load_sample_set", "write_sample_set", "BTF", "btf_info"]
