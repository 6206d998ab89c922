"""Helpers of the geometry tests (imported by the test modules)."""

import torch

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def canonical_mesh(verts, faces, edge_verts):
    """Order-free form of an extracted mesh: vertices keyed by their grid edge, faces as sorted rows of
    edge keys rotated so the smallest key comes first (orientation kept)."""
    key = edge_verts[:, 0].long() * (1 << 31) + edge_verts[:, 1].long()
    order = torch.argsort(key)
    rank = torch.empty_like(order)
    rank[order] = torch.arange(order.shape[0], device=order.device)
    f = rank[faces.long()]
    shift = f.argmin(1, keepdim=True)
    idx = (shift + torch.arange(3, device=f.device)) % 3
    f = torch.gather(f, 1, idx)
    f = f[torch.argsort(f[:, 0] * (1 << 42) + f[:, 1] * (1 << 21) + f[:, 2])]
    return key[order], verts[order], f


def signed_volume(verts, faces):
    """Volume enclosed by a closed triangle mesh (positive when outward oriented), float64."""
    v, f = verts.detach().double(), faces.long()
    return float((v[f[:, 0]] * torch.linalg.cross(v[f[:, 1]], v[f[:, 2]], dim=-1)).sum() / 6)


def edge_face_counts(faces):
    """(undirected edge -> number of faces, number of directed half-edges, number of unique directed)."""
    f = faces.long()
    d = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = int(f.max()) + 1 if f.numel() else 1
    und = torch.sort(d, dim=1).values
    _, counts = torch.unique(und[:, 0] * n + und[:, 1], return_counts=True)
    return counts, d.shape[0], torch.unique(d[:, 0] * n + d[:, 1]).shape[0]
