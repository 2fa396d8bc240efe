"""Textures (float32 mip chains) and a deterministic D3D11-style sampler.

See ``softpond.texture.texture`` for the data conventions and the mip filter, and
``softpond.texture.sampler`` for addressing, filtering and LOD rules.
"""

from .sampler import Sampler, compute_lod, projective_uv, projective_uv_bounds, sample, sample_projective
from .texture import Texture, mip_chain

__all__ = ["Sampler", "Texture", "compute_lod", "mip_chain", "projective_uv", "projective_uv_bounds", "sample", "sample_projective"]
