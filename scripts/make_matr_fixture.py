#!/usr/bin/env python
"""Regenerate tests/fixtures/matr_official/: outputs of the AUTHORS' 2D3D-MATR code (7-Scenes config E7,
`experiments/2d3dmatr.rgbdv2.stage4.level3.stage1/`) on CPU, seeded random weights, reduced widths.

This script is NOT imported by the package or the tests. It imports the authors' code at run time from
checkouts given on the command line; none of their code is copied into this repository. The pieces of their
dependency stack that cannot run on a CPU-only machine without compiled extensions are substituted by the
small functions below (our own code); see `install_substitutes()` and PROVENANCE.md.

Usage:
  python scripts/make_matr_fixture.py --matr /path/to/2D3DMATR --vision3d /path/to/vision3d \
      --data /path/to/tsdf-fusion-python/data --out tests/fixtures/matr_official [--schema-only]
Extra Python deps (besides torch/numpy/scipy/opencv): easydict, einops, scikit-image, tqdm.
"""
import argparse
import copy
import importlib
import json
import os
import os.path as osp
import struct
import subprocess
import sys
import types

import numpy as np
import torch

E7_REL = "experiments/2d3dmatr.rgbdv2.stage4.level3.stage1"  # the folder that really uses 7-Scenes (matr.md §0)


# ----------------------------------------------------------------------------------------------------------
# Substitutes (our own code)
# ----------------------------------------------------------------------------------------------------------
def grid_subsampling(points, lengths, voxel_size):
    """Substitute for vision3d.ext.grid_subsampling (csrc/cpu/grid_subsampling): voxel barycenters per batch
    element, origin = floor(min / vs) * vs, voxel key vx + dx*vy + dx*dy*vz. Output order: ascending voxel key
    (the C++ code emits std::unordered_map iteration order, which is implementation-defined)."""
    points = np.asarray(points, dtype=np.float32)
    lengths = np.asarray(lengths).astype(np.int64)
    vs = np.float32(voxel_size)
    out_points, out_lengths = [], []
    start = 0
    for n in lengths:
        cur = points[start : start + n, :3]
        start += n
        mn, mx = cur.min(0), cur.max(0)
        origin = np.floor(mn / vs) * vs
        dim_x = np.int64(np.floor((mx[0] - origin[0]) / vs)) + 1
        dim_y = np.int64(np.floor((mx[1] - origin[1]) / vs)) + 1
        v = np.floor((cur - origin) / vs).astype(np.int64)
        key = v[:, 0] + dim_x * v[:, 1] + dim_x * dim_y * v[:, 2]
        uniq, inv = np.unique(key, return_inverse=True)
        inv = inv.reshape(-1)
        sums = np.zeros((uniq.shape[0], 3), dtype=np.float64)
        np.add.at(sums, inv, cur)
        counts = np.bincount(inv, minlength=uniq.shape[0]).astype(np.float64)
        out_points.append((sums / counts[:, None]).astype(np.float32))
        out_lengths.append(uniq.shape[0])
    return np.concatenate(out_points, 0), np.asarray(out_lengths, dtype=np.int64)


def radius_neighbors(q_points, s_points, q_lengths, s_lengths, radius):
    """Substitute for vision3d.ext.radius_neighbors (csrc/cpu/radius_neighbors, nanoflann sorted=True):
    neighbours with squared distance < radius^2, sorted by distance (ties by index), global support indices,
    padded with total_s_points up to the largest neighbour count."""
    from scipy.spatial import cKDTree

    q_points = np.asarray(q_points, dtype=np.float32)
    s_points = np.asarray(s_points, dtype=np.float32)
    q_lengths = np.asarray(q_lengths).astype(np.int64)
    s_lengths = np.asarray(s_lengths).astype(np.int64)
    total_s = s_points.shape[0]
    r2 = np.float32(radius) * np.float32(radius)
    lists = []
    qs = ss = 0
    for qn, sn in zip(q_lengths, s_lengths):
        q = q_points[qs : qs + qn]
        s = s_points[ss : ss + sn]
        tree = cKDTree(s.astype(np.float64))
        cand = tree.query_ball_point(q.astype(np.float64), r=float(radius) * 1.0001 + 1e-7)
        for i, idx in enumerate(cand):
            idx = np.asarray(idx, dtype=np.int64)
            if idx.size:
                d2 = ((s[idx] - q[i]) ** 2).sum(1)  # float32, like nanoflann's L2_Simple_Adaptor<float>
                keep = d2 < r2
                idx, d2 = idx[keep], d2[keep]
                idx = idx[np.lexsort((idx, d2))]
            lists.append(idx + ss)
        qs += qn
        ss += sn
    max_n = max([len(x) for x in lists] + [0])
    out = np.full((len(lists), max_n), total_s, dtype=np.int64)
    for i, idx in enumerate(lists):
        out[i, : len(idx)] = idx
    return out


def keops_knn(q_points, s_points, k):
    """Substitute for vision3d.ops.knn.keops_knn (pykeops Kmin_argKmin on the Euclidean norm): exact
    pairwise Euclidean distances (no matmul trick) + ascending topk."""
    d = torch.cdist(q_points, s_points, compute_mode="donot_use_mm_for_euclid_dist")
    return d.topk(k, dim=-1, largest=False)


def read_ply_xyz(path):
    """Minimal binary little-endian / ascii PLY vertex reader (for open3d.io.read_point_cloud, used only to
    load vision3d's KPConv kernel disposition file k_015_center_3D.ply)."""
    with open(path, "rb") as f:
        header = []
        while True:
            line = f.readline().decode("ascii").strip()
            header.append(line)
            if line == "end_header":
                break
        fmt = [l for l in header if l.startswith("format")][0].split()[1]
        n = int([l for l in header if l.startswith("element vertex")][0].split()[2])
        props = [l.split() for l in header if l.startswith("property")]
        types_map = {"double": "d", "float64": "d", "float": "f", "float32": "f"}
        if fmt == "ascii":
            data = np.loadtxt(f, max_rows=n).reshape(n, -1)
        else:
            sfmt = "<" + "".join(types_map[p[1]] for p in props)
            size = struct.calcsize(sfmt)
            buf = f.read(size * n)
            data = np.array([struct.unpack_from(sfmt, buf, i * size) for i in range(n)])
    names = [p[2] for p in props]
    return data[:, [names.index("x"), names.index("y"), names.index("z")]]


class _Missing(types.ModuleType):
    """Module stub: any attribute is a function that raises (used for unavailable deps not on our path)."""

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)

        def f(*args, **kwargs):
            raise NotImplementedError(f"{self.__name__}.{name} is stubbed out (not on the 2D3D-MATR CPU path)")

        return f


def install_substitutes(vision3d_root, e7_dir):
    # 1. vision3d.ext (compiled C++/CUDA): only grid_subsampling + radius_neighbors are implemented.
    ext = _Missing("vision3d.ext")
    ext.grid_subsampling = grid_subsampling
    ext.radius_neighbors = radius_neighbors
    sys.modules["vision3d.ext"] = ext
    # 2. pykeops (JIT-compiled kernels): module stub; keops_knn is replaced after import (below).
    pk = _Missing("pykeops")
    pkt = _Missing("pykeops.torch")
    pk.torch = pkt
    sys.modules["pykeops"] = pk
    sys.modules["pykeops.torch"] = pkt
    # 3. open3d (compiled; only used to read the KPConv kernel .ply): minimal reader.
    o3d = _Missing("open3d")
    o3d_io, o3d_geo, o3d_util = _Missing("open3d.io"), _Missing("open3d.geometry"), _Missing("open3d.utility")

    class _PC:
        def __init__(self, pts=None):
            self.points = pts

    o3d_io.read_point_cloud = lambda p: _PC(read_ply_xyz(p))
    o3d_geo.PointCloud = _PC
    o3d_util.Vector3dVector = lambda x: np.asarray(x)
    o3d.io, o3d.geometry, o3d.utility = o3d_io, o3d_geo, o3d_util
    for name, m in [("open3d", o3d), ("open3d.io", o3d_io), ("open3d.geometry", o3d_geo), ("open3d.utility", o3d_util)]:
        sys.modules[name] = m
    # 4. debugging-only imports at module top level (ipdb, IPython.embed): stubs.
    for name in ["ipdb", "IPython"]:
        if importlib.util.find_spec(name) is None:
            sys.modules[name] = _Missing(name)
    # 5. hard-coded CUDA calls (.cuda(), torch.cuda.synchronize): no-ops on CPU.
    torch.Tensor.cuda = lambda self, *a, **k: self
    torch.nn.Module.cuda = lambda self, *a, **k: self
    torch.cuda.synchronize = lambda *a, **k: None
    # 6. numpy>=1.24 removed the np.float alias used throughout vision3d (read_image, PnP): restore it.
    np.float = float

    sys.path.insert(0, vision3d_root)
    sys.path.insert(0, e7_dir)
    import vision3d.utils.io as vio

    vio.ensure_dir = lambda p: None  # config.py creates /workspace/vision3d-output/... at import time
    import vision3d.ops  # noqa: F401

    # (`vision3d.ops.knn` as an attribute is the function; patch the module's global that knn() calls)
    sys.modules["vision3d.ops.knn"].keops_knn = keops_knn


# ----------------------------------------------------------------------------------------------------------
# Pairs: 7-Scenes redkitchen seq-01 frames from tsdf-fusion-python/data
IMAGE_FRAME = 400
CLOUD_FRAMES = [420, 440]  # pair 0: image 400 + cloud 420; pair 1: image 400 + cloud 440
CLOUD_PIXEL_STRIDE = 12  # cloud = depth of the cloud frame back-projected at every 12th pixel (rows and cols)


def build_dataset_dir(data_dir, root):
    """Lay out a tiny dataset in the format SevenScenes2D3DHardPairDataset reads (matr.md §1.1)."""
    import pickle

    scene_dir = osp.join(root, "data", "redkitchen")
    seq_dir = osp.join(scene_dir, "seq-01")
    os.makedirs(seq_dir, exist_ok=True)
    os.makedirs(osp.join(root, "metadata"), exist_ok=True)
    K = np.loadtxt(osp.join(data_dir, "camera-intrinsics.txt"))
    np.savetxt(osp.join(scene_dir, "camera-intrinsics.txt"), K)

    def link(name):
        dst = osp.join(seq_dir, name)
        if not osp.exists(dst):
            os.symlink(osp.abspath(osp.join(data_dir, name)), dst)

    from skimage import io as skio

    metadata = []
    T_wi = np.loadtxt(osp.join(data_dir, f"frame-{IMAGE_FRAME:06d}.pose.txt"))  # camera-to-world
    link(f"frame-{IMAGE_FRAME:06d}.color.jpg")
    link(f"frame-{IMAGE_FRAME:06d}.depth.png")
    for j in CLOUD_FRAMES:
        depth = skio.imread(osp.join(data_dir, f"frame-{j:06d}.depth.png")).astype(np.float64) / 1000.0
        v, u = np.meshgrid(np.arange(0, depth.shape[0], CLOUD_PIXEL_STRIDE), np.arange(0, depth.shape[1], CLOUD_PIXEL_STRIDE), indexing="ij")
        z = depth[v, u]
        ok = (z > 0) & (z <= 6.0)
        u, v, z = u[ok], v[ok], z[ok]
        pts = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], 1).astype(np.float32)
        np.save(osp.join(seq_dir, f"cloud_{j:06d}.npy"), pts)  # in camera-j coordinates
        T_wj = np.loadtxt(osp.join(data_dir, f"frame-{j:06d}.pose.txt"))
        cloud_to_image = np.linalg.inv(T_wi) @ T_wj
        metadata.append(
            dict(
                scene_name="redkitchen",
                image_file=f"redkitchen/seq-01/frame-{IMAGE_FRAME:06d}.color.jpg",
                depth_file=f"redkitchen/seq-01/frame-{IMAGE_FRAME:06d}.depth.png",
                cloud_file=f"redkitchen/seq-01/cloud_{j:06d}.npy",
                overlap=1.0,  # placeholder (not computed); passes E7's overlap_threshold 0.5
                cloud_to_image=cloud_to_image,
            )
        )
    # val = the same pairs: oca_bench's matr_pkl reader reads all three of 7-Scenes' subsets
    for subset in ["train", "val", "test"]:
        with open(osp.join(root, "metadata", f"{subset}-full.pkl"), "wb") as f:
            pickle.dump(metadata, f)
    return metadata


def to_saveable(x):
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().clone()
    if isinstance(x, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(x)).clone()
    if isinstance(x, (list, tuple)):
        return [to_saveable(v) for v in x]
    if isinstance(x, dict):
        return {k: to_saveable(v) for k, v in x.items()}
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    return x


def to_contiguous(x):
    if isinstance(x, torch.Tensor):
        return x.contiguous()
    if isinstance(x, list):
        return [to_contiguous(v) for v in x]
    if isinstance(x, dict):
        return {k: to_contiguous(v) for k, v in x.items()}
    return x


def run_pairs(args, e7_dir, make_cfg, create_model):
    import cv2
    from dataset import SevenScenes2D3DHardPairDataset  # their dataset.py re-exports vision3d's class
    from vision3d.utils.collate import GraphPyramid2D3DRegistrationCollateFn
    from vision3d.utils.dataloader import calibrate_neighbors_pack_mode
    from vision3d.utils.opencv import registration_with_pnp_ransac

    cfg = copy.deepcopy(make_cfg())
    for k, v in REDUCED.items():
        set_key(cfg, k, v)
    work = osp.join(args.work, "7scenes-fixture")
    build_dataset_dir(args.data, work)
    cfg.data.dataset_dir = work

    # ---- their data pipeline (E7/dataset.py: test_data_loader), without DataLoader workers ----
    np.random.seed(0)
    train_dataset = SevenScenes2D3DHardPairDataset(
        cfg.data.dataset_dir, "train", max_points=cfg.train.max_points, return_corr_indices=True,
        matching_radius_2d=cfg.data.matching_radius_2d, matching_radius_3d=cfg.data.matching_radius_3d,
        scene_name=cfg.train.scene_name, overlap_threshold=cfg.data.overlap_threshold, use_augmentation=True,
    )
    pb = cfg.model.point_backbone
    neighbor_limits = calibrate_neighbors_pack_mode(
        train_dataset, GraphPyramid2D3DRegistrationCollateFn, pb.num_stages, pb.base_voxel_size,
        pb.base_voxel_size * pb.kpconv_radius,
    )
    neighbor_limits = [int(x) for x in neighbor_limits]
    print("neighbor_limits", neighbor_limits)
    collate_fn = GraphPyramid2D3DRegistrationCollateFn(
        pb.num_stages, pb.base_voxel_size, pb.base_voxel_size * pb.kpconv_radius, neighbor_limits
    )
    test_dataset = SevenScenes2D3DHardPairDataset(
        cfg.data.dataset_dir, "test", max_points=cfg.test.max_points, return_corr_indices=True,
        matching_radius_2d=cfg.data.matching_radius_2d, matching_radius_3d=cfg.data.matching_radius_3d,
        scene_name=cfg.test.scene_name, overlap_threshold=cfg.data.overlap_threshold,
    )

    # ---- their model, seeded random weights (kernel points use np.random) ----
    np.random.seed(0)
    torch.manual_seed(0)
    model = create_model(cfg)
    sd = model.state_dict()
    # stored as float16 to fit the size budget; the model is run with exactly these (fp16-representable) values
    sd16 = {k: (v.half() if v.is_floating_point() else v) for k, v in sd.items()}
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in sd16.items()})
    model.eval()
    torch.save({k: v.clone() for k, v in sd16.items()}, osp.join(args.out, "weights.pt"))
    with open(osp.join(args.out, "schema_reduced.json"), "w") as f:
        json.dump(schema(sd), f, indent=1)

    inputs, outputs = [], []
    for idx in range(len(test_dataset)):
        batch = collate_fn([test_dataset[idx]])
        # their tester moves the batch to the GPU (vision3d.utils.tensor.to_cuda), which also makes every tensor
        # contiguous (the neighbour arrays are column slices); on CPU we do the .contiguous() part only.
        batch = to_contiguous(batch)
        with torch.no_grad():
            out = model(batch)
        # PnP as E7/eval.py does it (vision3d.utils.opencv.registration_with_pnp_ransac)
        cv2.setRNGSeed(0)
        est = registration_with_pnp_ransac(
            out["pcd_corr_points"].numpy(), out["img_corr_pixels"].numpy(), batch["intrinsics"].numpy(),
            num_iterations=cfg.ransac.num_iterations, distance_tolerance=cfg.ransac.distance_tolerance,
        )
        # the random-weight model yields < 4 fine matches, so the same PnP call is also run on the dataset's GT
        # 2D-3D correspondences (batch img_corr_pixels / pcd_corr_indices), same seed and parameters
        cv2.setRNGSeed(0)
        est_gt = registration_with_pnp_ransac(
            batch["points"][0][batch["pcd_corr_indices"]].numpy(), batch["img_corr_pixels"].numpy(),
            batch["intrinsics"].numpy(), num_iterations=cfg.ransac.num_iterations,
            distance_tolerance=cfg.ransac.distance_tolerance,
        )
        inputs.append(batch)
        outputs.append((out, est, est_gt))
    save_fixture(args, cfg, neighbor_limits, inputs, outputs)
    # the raw pairs in 2D3D-MATR's layout (links resolved), for oca_bench's matr_pkl reader: the
    # end-to-end test runs `python -m oca_bench.evaluate` on them
    import shutil

    shutil.rmtree(osp.join(args.out, "dataset"), ignore_errors=True)
    shutil.copytree(work, osp.join(args.out, "dataset"), symlinks=False)


FINE_IMG_STRIDE = 8  # img_feats_f is (H*W, C); stored on the rows/cols 0, 8, 16, ... grid + at the fine matches


def save_fixture(args, cfg, neighbor_limits, inputs, outputs):
    H, W = inputs[0]["image"].shape[-2:]
    grid = (torch.arange(0, H, FINE_IMG_STRIDE)[:, None] * W + torch.arange(0, W, FINE_IMG_STRIDE)[None, :]).reshape(-1)
    inp_list, out_list = [], []
    shared = {}
    for batch, (out, est, est_gt) in zip(inputs, outputs):
        b = to_saveable(batch)
        for key in ["image", "depth"]:  # both pairs use the same image frame -> share storage
            if key in shared and torch.equal(shared[key], b[key]):
                b[key] = shared[key]
            shared.setdefault(key, b[key])
        # index tensors stored as int32 (exact; `.long()` restores the collate's int64)
        for key in ["neighbors", "subsampling", "upsampling", "lengths"]:
            b[key] = [t.to(torch.int32) for t in b[key]]
        for key in ["img_corr_pixels", "img_corr_indices", "pcd_corr_indices"]:
            b[key] = b[key].to(torch.int32)
        inp_list.append(b)
        o = {}
        keep = [
            "img_feats_c", "pcd_feats_c", "pcd_feats_f", "pcd_points_c", "pcd_pixels_f", "img_num_nodes", "pcd_num_nodes",
            "img_node_corr_indices", "pcd_node_corr_indices", "img_node_corr_levels",
            "img_corr_indices", "img_corr_pixels", "img_corr_points", "pcd_corr_indices", "pcd_corr_points",
            "pcd_corr_pixels", "corr_scores",
            "gt_img_node_corr_indices", "gt_pcd_node_corr_indices", "gt_img_node_corr_overlaps",
            "gt_pcd_node_corr_overlaps", "gt_img_node_corr_levels",
        ]
        for k in keep:
            o[k] = to_saveable(out[k])
        # rows of output_dict["img_feats_f"] (H*W, C): on the stride-8 pixel grid, and at the fine matches
        o["img_feats_f_grid_indices"] = grid
        o["img_feats_f_grid"] = out["img_feats_f"][grid].clone()
        o["img_feats_f_at_corr"] = out["img_feats_f"][out["img_corr_indices"]].clone()
        for key in ["img_feats_f_grid_indices", "img_feats_f_grid", "img_feats_c"]:  # image-only -> same for both
            if key in shared and torch.equal(shared[key], o[key]):
                o[key] = shared[key]
            shared.setdefault(key, o[key])
        o["estimated_transform"] = None if est is None else torch.from_numpy(np.asarray(est, dtype=np.float64))
        o["estimated_transform_gt_corr"] = torch.from_numpy(np.asarray(est_gt, dtype=np.float64))
        out_list.append(o)
    torch.save(inp_list, osp.join(args.out, "inputs.pt"))
    torch.save(out_list, osp.join(args.out, "outputs.pt"))
    cfg_dump = {k: get_key(cfg, k) for k in REDUCED}
    with open(osp.join(args.out, "config.json"), "w") as f:
        json.dump(
            {"changed_from_E7_config": cfg_dump, "neighbor_limits_calibrated": neighbor_limits,
             "full_config": json.loads(json.dumps(cfg, default=str))}, f, indent=1)
    for i, o in enumerate(out_list):
        print(f"pair {i}: points {inp_list[i]['points'][0].shape[0]}, nodes {o['pcd_num_nodes']}, "
              f"coarse corr {o['img_node_corr_indices'].shape[0]}, fine corr {o['corr_scores'].shape[0]}, "
              f"est {o['estimated_transform']}, est_gt_corr {o['estimated_transform_gt_corr']}, "
              f"gt {inp_list[i]['transform']}")


# ----------------------------------------------------------------------------------------------------------
def schema(sd):
    return {k: list(v.shape) for k, v in sd.items()}


REDUCED = {
    # their config keys -> reduced values (everything else stays at the E7 defaults).
    # vision3d's GroupNorm builder needs >= 16 channels per GN layer (>= 2 groups of 8), hence the minimums:
    # image init_dim >= 16; point init_dim >= 32 (KPResidualBlock's middle width is out/4).
    "model.image_backbone.init_dim": 16,      # 128 -> 16: image widths 16/32/64
    "model.image_backbone.output_dim": 16,    # 128 -> 16: fine image feature dim
    "model.point_backbone.init_dim": 32,      # 64 -> 32: point widths 32/64/128/256/512
    "model.point_backbone.output_dim": 16,    # 128 -> 16: fine point feature dim (= image output_dim)
    "model.transformer.img_input_dim": 64,    # 512 -> 64 (= 4 * image init_dim, enc4 width)
    "model.transformer.pcd_input_dim": 512,   # 1024 -> 512 (= 16 * point init_dim, stage-3 width)
    "model.transformer.hidden_dim": 32,       # 256 -> 32 (4 heads of 8)
    "model.transformer.output_dim": 32,       # 256 -> 32 (coarse feature dim; FeaturePyramid width)
}


def set_key(cfg, dotted, value):
    node = cfg
    parts = dotted.split(".")
    for p in parts[:-1]:
        node = node[p]
    node[parts[-1]] = value


def get_key(cfg, dotted):
    node = cfg
    for p in dotted.split("."):
        node = node[p]
    return node


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--matr", required=True)
    ap.add_argument("--vision3d", required=True)
    ap.add_argument("--data", required=True, help="tsdf-fusion-python/data (7-Scenes redkitchen frames)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--work", default="/tmp/matr_fixture_work", help="scratch dir for the tiny dataset layout")
    ap.add_argument("--schema-only", action="store_true")
    args = ap.parse_args()
    e7_dir = osp.join(args.matr, E7_REL)
    os.makedirs(args.out, exist_ok=True)
    install_substitutes(args.vision3d, e7_dir)

    from config import make_cfg  # their E7 config
    from model import create_model  # their E7 model

    cfg_full = make_cfg()
    np.random.seed(0)
    torch.manual_seed(0)
    full_sd = create_model(cfg_full).state_dict()
    with open(osp.join(args.out, "schema_full.json"), "w") as f:
        json.dump(schema(full_sd), f, indent=1)
    print("full model:", len(full_sd), "tensors,", sum(v.numel() for v in full_sd.values()), "values")
    del full_sd
    if args.schema_only:
        return
    run_pairs(args, e7_dir, make_cfg, create_model)


if __name__ == "__main__":
    main()
