"""Communication graphs (Assumption A1) and their Laplacian spectra."""

from zihdesign.graph._families import FAMILIES, family
from zihdesign.graph._graph import Graph
from zihdesign.graph._plot import plot_graph
from zihdesign.graph._spectrum import Spectrum, laplacian_spectrum

__all__ = ["FAMILIES", "Graph", "Spectrum", "family", "laplacian_spectrum", "plot_graph"]
