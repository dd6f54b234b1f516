"""A faster CPU path for ocnn's octree convolution, with the same weights and results.

ocnn's ``block_gemm`` builds each convolution's column matrix by zero-filling a buffer and
assigning the valid neighbours through boolean masks (``buffer[valid] = data[neigh[valid]]``):
on a CPU the masks' ``nonzero`` scans and the masked scatter cost as much as the matrix
product itself. :class:`GatherOctreeConv` appends one zero row to the input instead, points
every missing neighbour (-1) at it and gathers the whole column matrix with one index
operation, then multiplies as ocnn does. The column matrix holds the same numbers, so the
output is the same; autograd differentiates the gather and the product (training works too).

:func:`use_gather_convs` switches every plain :class:`ocnn.nn.OctreeConv` of a module to it
(the deconvolutions keep ocnn's own path); the state dict does not change.
"""

from __future__ import annotations

import ocnn
import torch
from ocnn.octree import Octree

__all__ = ["GatherOctreeConv", "use_gather_convs"]


class GatherOctreeConv(ocnn.nn.OctreeConv):
    """:class:`ocnn.nn.OctreeConv` whose column matrix is one gather from a zero-padded input."""

    def block_gemm(self, data: torch.Tensor, octree: Octree, depth: int) -> torch.Tensor:
        """(nnum_in, C_in) features -> (rows of the neighbourhood table, C_out), as ocnn's."""
        neigh = octree.get_neigh(depth, self.kernel, self.stride, self.nempty)  # (N, K), -1 = none
        padded = torch.cat([data, data.new_zeros(1, data.shape[1])])
        rows = torch.where(neigh >= 0, neigh, data.shape[0]).flatten()
        col = padded.index_select(0, rows).view(neigh.shape[0], -1)  # (N, K * C_in)
        out = torch.mm(col, self.weights.to(data.dtype).flatten(0, 1))
        if self.use_bias:
            out = out + self.bias
        return out


def use_gather_convs(module: torch.nn.Module) -> int:
    """Switch every plain :class:`ocnn.nn.OctreeConv` below ``module`` (not its subclasses,
    such as the deconvolution) to :class:`GatherOctreeConv`, in place. Returns how many."""
    n = 0
    for m in module.modules():
        if type(m) is ocnn.nn.OctreeConv:
            m.__class__ = GatherOctreeConv
            n += 1
    return n
