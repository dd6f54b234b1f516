"""A faster CPU path for ocnn's octree convolution, with the same weights and results.

ocnn's ``block_gemm`` builds each convolution's column matrix by zero-filling a buffer and
assigning the valid neighbours through boolean masks (``buffer[valid] = data[neigh[valid]]``):
on a CPU the masks' ``nonzero`` scans and the masked scatter cost as much as the matrix
product itself. :class:`GatherOctreeConv` appends one zero row to the input instead, points
every missing neighbour (-1) at it and gathers the whole column matrix with one index
operation, then multiplies as ocnn does. The column matrix holds the same numbers, so the
output is the same; autograd differentiates the gather and the product (training works too).

ocnn's deconvolution runs the same column product and adds every column row into the output
with ``scatter_add`` through boolean masks. For the decoder's upsampling (kernel 2, stride 2)
each output node is the child of exactly one input node, so :class:`GatherOctreeDeconv` copies
the rows into place with one ``index_copy`` (adding into zeros changes no value).

:func:`use_gather_convs` switches every plain :class:`ocnn.nn.OctreeConv` and
:class:`ocnn.nn.OctreeDeconv` of a module to these; the state dict does not change.
"""

from __future__ import annotations

import ocnn
import torch
from ocnn.octree import Octree

from ocnn.nn import octree_depad

__all__ = ["GatherOctreeConv", "GatherOctreeDeconv", "use_gather_convs"]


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


class GatherOctreeDeconv(ocnn.nn.OctreeDeconv):
    """:class:`ocnn.nn.OctreeDeconv` whose kernel-2, stride-2 case copies the column rows to the
    children instead of scatter-adding them (other kernels and strides: ocnn's path)."""

    def forward(self, data: torch.Tensor, octree: Octree, depth: int) -> torch.Tensor:
        """(nnum[depth] or nnum_nempty[depth], C_in) -> (rows of level depth + 1, C_out), as ocnn's."""
        if self.stride != 2 or self.kernel != "222":
            return super().forward(data, octree, depth)
        if not self.nempty:
            data = octree_depad(data, octree, depth)
        neigh = octree.get_neigh(depth + 1, self.kernel, self.stride, self.nempty)  # (N, 8): the children
        out_h = int((octree.nnum_nempty if self.nempty else octree.nnum)[depth + 1])
        col = torch.mm(data, self.weights.to(data.dtype).flatten(0, 1).t())  # (N, 8 * C_out)
        idx, rows = neigh.flatten(), col.view(-1, self.out_channels)
        if bool((idx < 0).any()):  # with nempty: the empty children have no output row
            keep = idx >= 0
            idx, rows = idx[keep], rows[keep]
        out = col.new_zeros(out_h, self.out_channels).index_copy(0, idx, rows)
        if self.use_bias:
            out = out + self.bias
        return out


def use_gather_convs(module: torch.nn.Module) -> int:
    """Switch every plain :class:`ocnn.nn.OctreeConv` below ``module`` to
    :class:`GatherOctreeConv` and every plain :class:`ocnn.nn.OctreeDeconv` to
    :class:`GatherOctreeDeconv`, in place. Returns how many modules were switched."""
    n = 0
    for m in module.modules():
        if type(m) is ocnn.nn.OctreeConv:
            m.__class__ = GatherOctreeConv
            n += 1
        elif type(m) is ocnn.nn.OctreeDeconv:
            m.__class__ = GatherOctreeDeconv
            n += 1
    return n
