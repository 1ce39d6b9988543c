"""Communication graphs (Assumption A1), their Laplacian spectra and the Laplacian check."""

from zihdesign.graph._failures import (
    MAX_FAMILY_MEMBERS,
    LinkFailureFamily,
    edge_connectivity,
    link_failure_family,
    weyl_lambda2_bound,
)
from zihdesign.graph._families import FAMILIES, family
from zihdesign.graph._graph import Graph
from zihdesign.graph._laplacian import LaplacianMatrix, validate_laplacian
from zihdesign.graph._plot import plot_graph
from zihdesign.graph._spectrum import Spectrum, laplacian_spectrum

__all__ = [
    "FAMILIES",
    "MAX_FAMILY_MEMBERS",
    "Graph",
    "LaplacianMatrix",
    "LinkFailureFamily",
    "Spectrum",
    "edge_connectivity",
    "family",
    "laplacian_spectrum",
    "link_failure_family",
    "plot_graph",
    "validate_laplacian",
    "weyl_lambda2_bound",
]
