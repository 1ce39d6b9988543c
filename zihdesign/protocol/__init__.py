"""The zooming-in-and-holding law itself, each piece once (Sections III and IV).

- :func:`quantize`, :func:`bits_per_sample` -- the uniform quantizer (20) and its bit count.
"""

from zihdesign.protocol._quantizer import bits_per_sample, quantize, quantize_into

__all__ = ["bits_per_sample", "quantize", "quantize_into"]
