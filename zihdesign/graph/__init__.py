"""Communication graphs (Assumption A1) and their Laplacian spectra."""

from ._families import FAMILIES, family
from ._graph import Graph
from ._spectrum import Spectrum, laplacian_spectrum

__all__ = ["FAMILIES", "Graph", "Spectrum", "family", "laplacian_spectrum"]
