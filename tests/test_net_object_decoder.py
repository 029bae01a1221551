"""recon.net.object_decoder: scatter / sample, shapes, gradients, marching cubes of a sphere."""
from __future__ import annotations

import numpy as np
import torch

from recon.net.config import NetConfig
from recon.net.object_decoder import ObjectDecoder, extract_mesh, sample_planes, scatter_planes


def test_scatter_then_sample_at_a_cell_centre_reads_the_point_feature():
    D, h = 8, 0.1
    cell = 2 * h / D
    xyz = torch.tensor([[[-h + 2.5 * cell, -h + 5.5 * cell, -h + 0.5 * cell]]], dtype=torch.float64)
    f = torch.tensor([[[2.0, -1.0]]], dtype=torch.float64)
    planes = scatter_planes(xyz, f, D, h)
    assert planes.shape == (1, 3, 2, D, D)
    assert torch.allclose(planes[0, 0, :, 5, 2], f[0, 0])      # xy plane: row y=5, col x=2
    assert torch.allclose(planes[0, 2, :, 0, 5], f[0, 0])      # yz plane: row z=0, col y=5
    assert torch.allclose(sample_planes(planes, xyz, h)[0, 0], 3 * f[0, 0])


def test_decoder_shapes_and_gradients():
    cfg = NetConfig.tiny()
    torch.manual_seed(0)
    dec = ObjectDecoder.from_config(cfg)
    fv = torch.randn(2, 50, cfg.feat_dim, requires_grad=True)
    xyz = (torch.rand(2, 50, 3) - 0.5) * 0.3
    q = (torch.rand(2, 70, 3) - 0.5) * 0.4
    sdf = dec(fv, xyz, q)
    assert sdf.shape == (2, 70)
    sdf.sum().backward()
    assert fv.grad.abs().sum() > 0
    grid, (lo, hi) = dec.sdf_grid(dec.planes(fv, xyz).detach(), 9)
    assert grid.shape == (2, 9, 9, 9) and np.allclose(hi, cfg.half_extent)
    # batch items independent
    alone = dec(fv[1:], xyz[1:], q[1:])
    assert torch.allclose(alone[0], sdf[1], atol=1e-6)


def test_marching_cubes_of_an_analytic_sphere_has_the_right_radius():
    r, c, n = 0.05, np.array([0.01, -0.02, 0.005]), 41
    lo, hi = np.full(3, -0.1), np.full(3, 0.1)
    lin = [np.linspace(lo[i], hi[i], n) for i in range(3)]
    X = np.stack(np.meshgrid(*lin, indexing="ij"), -1)
    sdf = np.linalg.norm(X - c, axis=-1) - r
    v, f = extract_mesh(sdf, (lo, hi))
    rad = np.linalg.norm(v - c, axis=1)
    assert abs(rad.mean() - r) < 2e-4 and rad.max() - rad.min() < 1e-3
    # outward winding: positive signed volume close to 4/3 pi r^3
    a, b, d = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, d)).sum() / 6
    assert abs(vol / (4 / 3 * np.pi * r ** 3) - 1) < 0.03
    ev, ef = extract_mesh(sdf + 1.0, (lo, hi))
    assert ev.shape == (0, 3) and ef.shape == (0, 3)


def test_a_mesh_cut_by_the_grid_edge_is_closed():
    n = 21
    lin = np.linspace(-0.1, 0.1, n)
    X = np.stack(np.meshgrid(lin, lin, lin, indexing="ij"), -1)
    sdf = X[..., 2] - 0.02                       # half-space z < 2 cm: reaches every edge
    v, f = extract_mesh(sdf, (np.full(3, -0.1), np.full(3, 0.1)))
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()                  # every edge shared by two faces: closed
    a, b, d = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    assert np.einsum("ij,ij->i", a, np.cross(b, d)).sum() / 6 > 0


def test_the_banded_grid_equals_the_full_grid_near_the_surface():
    """Coarse-to-fine decoding (the tracker's mesh path) gives the full grid's values wherever
    marching cubes looks, and the same mesh, for a decoder whose SDF is a sphere's."""
    torch.manual_seed(0)
    dec = ObjectDecoder(8, 8, 0.15, unet_depth=1, hidden=8, layers=2)
    c = torch.tensor([0.01, -0.02, 0.015])
    dec.query = lambda planes, q: (q - c).norm(dim=-1) - 0.05     # analytic stand-in SDF
    planes = torch.zeros(1, 3, 8, 8, 8)
    full, b = dec.sdf_grid(planes, 33)
    band, b2 = dec.sdf_grid_banded(planes, 33)
    assert band.shape == full.shape and np.allclose(b[0], b2[0])
    near = full.abs() < 0.02
    assert near.sum() > 100 and torch.allclose(band[near], full[near], atol=1e-6)
    assert ((band < 0) == (full < 0)).all()                 # the sign everywhere
    vf, ff = extract_mesh(full[0], b)
    vb, fb = extract_mesh(band[0], b2)
    assert len(ff) == len(fb) and np.allclose(vf, vb, atol=1e-6)
