"""PyTorch side of the decoder-path benchmark (`docs/benchmarks.md`, Training).

The same work as `dhm-train`'s `train_step` bench, written the way the
authors' reference code does it in PyTorch (dense, vectorised), on the
bundled hand model (`assets/hand_model`, the reference file format):

- decoder: the reference layout's three correctives, each Linear, ReLU,
  Linear, N(0, 0.01) weights: skeleton dS (32 -> 64 -> 66), identity vertex
  dM_beta (32 -> 256 -> 3V), pose vertex dM_theta (the detached [22, 3]
  Euler array -> 256 -> 3V);
- FK with the skeleton corrective in the local translations, R = Rz Ry Rx,
  the root placed by Kabsch (SVD, gradient through it) of the refined rest
  palm joints onto the targets; LBS against the unrefined inverse binds;
- losses: pose (masked L1, mean), rigid penetration (10 spheres a bone,
  radii from the refined rest mesh, detached; pairs of bones sharing no
  joint), non-rigid penetration (the four distal finger bones against the
  `thumb1` and `wrist` skins), uniform Laplacian (squared, weight 5);
- `decoder_path`: forward, backward, one Adam step (the skeleton corrective
  in its own group, as the trainer's), medians over the repetitions;
- `decode_inference`: decoder (identity correctives computed once) + FK +
  LBS, no graph, root = identity.

The fixture is the bench's: targets = rest joints + 100 mm along x, theta
uniform in [-0.5, 0.5) from SplitMix64(5). Not part of CI; run it in a
scratch virtual environment with a torch CPU wheel (see
`xtask/torch/compare_training.sh`):

    OMP_NUM_THREADS=2 OMP_WAIT_POLICY=ACTIVE python xtask/torch/decoder_bench.py [ROUNDS]

Prints one line per workload, and the step-0 loss terms (a check that
both sides do the same work).
"""

import os
import statistics
import sys
import time

import torch
from torch import nn

HERE = os.path.dirname(os.path.abspath(__file__))
HAND = os.path.join(HERE, "..", "..", "assets", "hand_model")
ROOT = 21
PALM = [8, 12, 16, 20, 21]
FINGERTIP_BONES = [(6, 5), (10, 9), (14, 13), (18, 17)]
PALM_SKIN_JOINTS = [3, 21]
SPHERES = 10


def rows(path):
    with open(path) as f:
        return [line.split() for line in f if line.strip() and not line.startswith("#")]


def load_hand():
    names, parents = [], []
    for name, jid, parent in rows(os.path.join(HAND, "skeleton.txt")):
        assert int(jid) == len(names)
        names.append(name)
        parents.append(int(parent))
    index = {n: i for i, n in enumerate(names)}

    def mats(file):
        out = torch.zeros(len(names), 4, 4, dtype=torch.float64)
        for r in rows(os.path.join(HAND, file)):
            out[index[r[0]]] = torch.tensor([float(v) for v in r[1:17]]).view(4, 4)
        return out

    verts, faces = [], []
    with open(os.path.join(HAND, "hand.obj")) as f:
        for line in f:
            p = line.split()
            if not p:
                continue
            if p[0] == "v":
                verts.append([10.0 * float(v) for v in p[1:4]])  # cm -> mm
            elif p[0] == "f":
                faces.append([int(v.split("/")[0]) - 1 for v in p[1:4]])
    weights = torch.zeros(len(verts), len(names), dtype=torch.float64)
    for r in rows(os.path.join(HAND, "skinning_weight.txt")):
        v = int(r[0])
        for k in range(1, len(r), 2):
            weights[v, index[r[k]]] = float(r[k + 1])
    return {
        "parents": parents,
        "local": mats("local_pose.txt"),
        "global": mats("global_pose.txt"),
        "global_inv": mats("global_pose_inv.txt"),
        "verts": torch.tensor(verts, dtype=torch.float64),
        "faces": torch.tensor(faces),
        "weights": weights,
    }


def dof_mask():
    """[22, 3] of the reference DOF mask: tips none, *3/*2 z, *1 and thumb0 xyz."""
    mask = torch.zeros(22, 3, dtype=torch.bool)
    # Thumb: 0 tip, 1 thumb3, 2 thumb2, 3 thumb1, 4 thumb0; the other
    # fingers: tip, *3, *2, *1 from `first`.
    mask[[1, 2], 2] = True
    mask[3] = True
    mask[4] = True
    for first in (5, 9, 13, 17):
        mask[[first + 1, first + 2], 2] = True
        mask[first + 3] = True
    assert int(mask.sum()) == 28
    return mask


def euler_matrices(e):
    """R = Rz Ry Rx of [..., 3] Euler angles (x, y, z), [..., 3, 3]."""
    x, y, z = e.unbind(-1)
    cx, sx, cy, sy, cz, sz = x.cos(), x.sin(), y.cos(), y.sin(), z.cos(), z.sin()
    one, zero = torch.ones_like(x), torch.zeros_like(x)
    rx = torch.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], -1)
    ry = torch.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1)
    rz = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], -1)
    shape = e.shape[:-1] + (3, 3)
    return rz.view(shape) @ ry.view(shape) @ rx.view(shape)


def levels(parents):
    depth = [0] * len(parents)
    for j in range(len(parents)):
        k, d = j, 0
        while parents[k] >= 0:
            k, d = parents[k], d + 1
        depth[j] = d
    return [[j for j in range(len(parents)) if depth[j] == d] for d in range(1, max(depth) + 1)]


def mlp(d_in, hidden, d_out):
    net = nn.Sequential(nn.Linear(d_in, hidden), nn.ReLU(), nn.Linear(hidden, d_out))
    for m in net:
        if isinstance(m, nn.Linear):
            nn.init.normal_(m.weight, 0.0, 0.01)
            nn.init.zeros_(m.bias)
    return net


class Decoder(nn.Module):
    def __init__(self, nv):
        super().__init__()
        self.nv = nv
        self.register_buffer("beta", torch.randn(1, 32))
        self.skeleton = mlp(32, 64, 66)
        self.identity = mlp(32, 256, 3 * nv)
        self.pose = mlp(66, 256, 3 * nv)


class Pipeline:
    def __init__(self, hand):
        f32 = torch.float32
        self.parents = hand["parents"]
        self.levels = levels(self.parents)
        self.level_index = [torch.tensor(level) for level in self.levels]
        self.local = hand["local"].to(f32)
        self.root_rest = hand["global"][ROOT].to(f32)
        self.inv_bind = hand["global_inv"].to(f32)
        self.verts = hand["verts"].to(f32)
        self.weights = hand["weights"].to(f32)
        self.mask = dof_mask()
        nv = self.verts.shape[0]
        seg = hand["weights"].argmax(1)
        self.skins = [torch.nonzero(seg == j).flatten() for j in PALM_SKIN_JOINTS]
        # Bones (parent -> child), spheres at t = k / 10 along each.
        bones = [(p, c) for c, p in enumerate(self.parents) if p >= 0]
        self.bones = bones
        t = torch.arange(SPHERES, dtype=f32) / SPHERES
        self.sphere_t = t
        self.bone_start = torch.tensor([p for p, _ in bones])
        self.bone_end = torch.tensor([c for _, c in bones])
        pair = torch.tensor(
            [[len({a[0], a[1]} & {b[0], b[1]}) == 0 for b in bones] for a in bones]
        )
        self.pair_mask = pair.repeat_interleave(SPHERES, 0).repeat_interleave(SPHERES, 1).to(f32)
        self.num_pairs = float(pair.sum())
        self.tip_bones = [bones.index(b) for b in FINGERTIP_BONES]
        # Uniform Laplacian L = I - D^-1 A from the face edges, as sparse
        # CSR matrices (L and its transpose for the backward).
        faces = hand["faces"]
        e = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        e = torch.unique(torch.cat([e, e.flip(1)]), dim=0)
        deg = torch.bincount(e[:, 0], minlength=nv).to(f32)
        idx = torch.cat([e.t(), torch.arange(nv).repeat(2, 1)], 1)
        vals = torch.cat([-1.0 / deg[e[:, 0]], torch.ones(nv)])
        lap = torch.sparse_coo_tensor(idx, vals, (nv, nv)).coalesce()
        self.laplacian = (lap.to_sparse_csr(), lap.t().coalesce().to_sparse_csr())

    def euler(self, theta):
        b = theta.shape[0]
        e = theta.new_zeros(b, 22 * 3)
        e[:, self.mask.flatten()] = theta
        return e.view(b, 22, 3)

    def refined_local(self, ds):
        """Local rest transforms [22, 4, 4] with the skeleton corrective ds
        [22, 3] in their translation columns (rows 0-2, column 3)."""
        return self.local + nn.functional.pad(ds.view(22, 3, 1), (3, 0, 0, 1))

    def rest_and_posed(self, ds, euler, target):
        """Refined rest joints [22, 3], refined rest globals [22, 4, 4] and
        posed globals [B, 22, 4, 4] (root by Kabsch onto target [B, 22, 3])."""
        b = euler.shape[0]
        local = self.refined_local(ds)
        rest = [None] * 22
        rest[ROOT] = self.root_rest
        for level in self.levels:
            for j in level:
                rest[j] = rest[self.parents[j]] @ local[j]
        rest = torch.stack(rest)
        rest_joints = rest[:, :3, 3]
        # Root: Kabsch of the refined rest palm joints onto the targets.
        a = rest_joints[PALM].unsqueeze(0).expand(b, -1, -1)
        tb = target[:, PALM]
        ca, cb = a.mean(1, keepdim=True), tb.mean(1, keepdim=True)
        h = (a - ca).transpose(1, 2) @ (tb - cb)
        u, _, vt = torch.linalg.svd(h)
        v = vt.transpose(1, 2)
        d = torch.det(v @ u.transpose(1, 2))
        flip = torch.ones(b, 3)
        flip[:, 2] = torch.where(d < 0, -1.0, 1.0)
        r = (v * flip.unsqueeze(1)) @ u.transpose(1, 2)
        t = cb.squeeze(1) - (r @ ca.squeeze(1).unsqueeze(-1)).squeeze(-1)
        rigid = torch.cat([torch.cat([r, t.unsqueeze(-1)], 2), torch.tensor([0.0, 0, 0, 1]).expand(b, 1, 4)], 1)
        return rest_joints, rest, self.pose(rigid, euler, local)

    def pose(self, root, euler, local):
        b = euler.shape[0]
        rot = nn.functional.pad(euler_matrices(euler), (0, 1, 0, 1))
        rot[..., 3, 3] = 1.0
        g = [None] * 22
        g[ROOT] = root @ self.root_rest
        for level, idx in zip(self.levels, self.level_index):
            par = torch.stack([g[self.parents[j]] for j in level], 1)
            out = par @ (local[idx].unsqueeze(0) @ rot[:, idx])
            for k, j in enumerate(level):
                g[j] = out[:, k]
        return torch.stack(g, 1)

    def skin(self, g, offsets):
        """LBS of the template plus offsets [B or 1, V, 3] by globals g [B, 22, 4, 4]."""
        b = g.shape[0]
        t = (g @ self.inv_bind)[:, :, :3, :].reshape(b, 22, 12)
        blend = (self.weights @ t).view(b, -1, 3, 4)
        x = self.verts + offsets
        return (blend[..., :3] @ x.unsqueeze(-1)).squeeze(-1) + blend[..., 3]


class SparseApply(torch.autograd.Function):
    """`L x` for a sparse [V, V] matrix L (CSR, with its transpose for the
    backward) applied to every sample of x [B, V, 3] in one product."""

    @staticmethod
    def forward(ctx, x, mat, mat_t):
        ctx.mat_t = mat_t
        b, v, _ = x.shape
        y = mat @ x.permute(1, 0, 2).reshape(v, b * 3)
        return y.view(v, b, 3).permute(1, 0, 2)

    @staticmethod
    def backward(ctx, g):
        b, v, _ = g.shape
        dx = ctx.mat_t @ g.permute(1, 0, 2).reshape(v, b * 3)
        return dx.view(v, b, 3).permute(1, 0, 2), None, None


def losses(pipe, rest_joints, rest_verts, joints, verts, target, valid):
    b = joints.shape[0]
    pose = ((joints - target).abs() * valid.unsqueeze(-1)).mean()
    # Sphere centres and detached radii on the refined rest skeleton and mesh.
    t = pipe.sphere_t.view(1, 1, SPHERES, 1)

    def centres(j):
        s, e = j[:, pipe.bone_start].unsqueeze(2), j[:, pipe.bone_end].unsqueeze(2)
        return (s + t * (e - s)).reshape(j.shape[0], -1, 3)

    def nearest(points, cloud):
        """Distance from each point [..., N, 3] to its closest point of cloud [..., M, 3]."""
        d2 = (
            points.square().sum(-1, keepdim=True)
            - 2.0 * points @ cloud.transpose(-1, -2)
            + cloud.square().sum(-1).unsqueeze(-2)
        )
        return d2.min(-1).values.clamp_min(0.0).sqrt()

    with torch.no_grad():
        rc = centres(rest_joints.unsqueeze(0))[0]
        radii = nearest(rc, rest_verts)
    c = centres(joints)
    dist = torch.cdist(c, c)
    overlap = torch.relu(radii.view(1, -1, 1) + radii.view(1, 1, -1) - dist) * pipe.pair_mask
    rigid = overlap.sum() / (SPHERES * SPHERES * pipe.num_pairs * b)
    # Non-rigid: fingertip bones' spheres against the palm skins.
    tips = torch.cat([torch.arange(k * SPHERES, (k + 1) * SPHERES) for k in pipe.tip_bones])
    tip_c = c[:, tips]
    tip_r = radii[tips].view(1, 4, SPHERES)
    terms = []
    for skin in pipe.skins:
        d = nearest(tip_c, verts[:, skin]).view(b, 4, SPHERES)
        inside = d < tip_r
        first = torch.where(inside.any(2), inside.float().argmax(2), SPHERES)
        keep = (torch.arange(SPHERES).view(1, 1, -1) >= first.unsqueeze(-1)).float()
        n = keep.sum(2).clamp_min(1.0)
        terms.append(((d - tip_r) * keep).sum(2).div(n).abs())
    non_rigid = torch.stack(terms).mean()
    lap = SparseApply.apply(verts, *pipe.laplacian)
    laplacian = lap.square().sum(-1).mean()
    total = pose + rigid + 5.0 * non_rigid + 5.0 * laplacian
    return total, {"pose": pose, "rigid": rigid, "non_rigid": non_rigid, "laplacian": laplacian}


def splitmix_theta(b):
    state = 5
    mask = (1 << 64) - 1
    out = []
    for _ in range(b * 28):
        state = (state + 0x9E3779B97F4A7C15) & mask
        z = state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
        z ^= z >> 31
        out.append(-0.5 + (z >> 11) / float(1 << 53))
    return torch.tensor(out, dtype=torch.float32).view(b, 28)


def decoder_path(pipe, dec, opt, theta, target, valid):
    ds = dec.skeleton(dec.beta).view(22, 3)
    dm_beta = dec.identity(dec.beta).view(1, -1, 3)
    euler = pipe.euler(theta)
    dm_theta = dec.pose(euler.detach().reshape(theta.shape[0], 66)).view(theta.shape[0], -1, 3)
    rest_joints, rest, g = pipe.rest_and_posed(ds, euler, target)
    # The refined rest mesh: skinned by the refined rest skeleton.
    rest_verts = pipe.skin(rest.unsqueeze(0), dm_beta)[0]
    verts = pipe.skin(g, dm_beta + dm_theta)
    joints = g[:, :, :3, 3]
    total, terms = losses(pipe, rest_joints, rest_verts.detach(), joints, verts, target, valid)
    opt.zero_grad(set_to_none=True)
    total.backward()
    opt.step()
    return terms


def inference(pipe, dec, dm_beta, theta):
    with torch.no_grad():
        ds = dec.skeleton(dec.beta).view(22, 3)
        euler = pipe.euler(theta)
        b = theta.shape[0]
        dm_theta = dec.pose(euler.reshape(b, 66)).view(b, -1, 3)
        g = pipe.pose(torch.eye(4).expand(b, 4, 4), euler, pipe.refined_local(ds))
        return pipe.skin(g, dm_beta + dm_theta)


def timed(f, reps):
    """Median and fastest of `reps` calls after two warm-up calls (seconds)."""
    for _ in range(2):
        f()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times)


def check_rest_pose(pipe):
    """Zero pose, no correctives, root = identity: the template itself."""
    with torch.no_grad():
        g = pipe.pose(torch.eye(4).expand(1, 4, 4), torch.zeros(1, 22, 3), pipe.local)
        v = pipe.skin(g, torch.zeros(1, 1, 3))[0]
        err = (v - pipe.verts).abs().max().item()
        assert err < 1e-2, f"rest pose LBS is off the template by {err} mm"


def main():
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    torch.manual_seed(1)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    hand = load_hand()
    pipe = Pipeline(hand)
    check_rest_pose(pipe)
    nv = pipe.verts.shape[0]
    rest_joints = hand["global"][:, :3, 3].to(torch.float32)
    for b in (8, 32):
        dec = Decoder(nv)
        groups = [
            {"params": [p for n, p in dec.named_parameters() if not n.startswith("skeleton")], "lr": 1e-4},
            {"params": dec.skeleton.parameters(), "lr": 1e-5},
        ]
        opt = torch.optim.Adam(groups, fused=True)
        theta = splitmix_theta(b)
        target = (rest_joints + torch.tensor([100.0, 0, 0])).expand(b, -1, -1).contiguous()
        valid = torch.ones(b, 22)
        terms = decoder_path(pipe, dec, opt, theta, target, valid)
        print(
            f"decoder_path B={b} step 0: "
            + ", ".join(f"{k} {v.item():.6g}" for k, v in terms.items())
        )
        med, fast = timed(lambda: decoder_path(pipe, dec, opt, theta, target, valid), reps)
        print(f"decoder_path B={b}: median {med * 1e3:.1f} ms (fastest {fast * 1e3:.1f})")
    dec = Decoder(nv)
    with torch.no_grad():
        dm_beta = dec.identity(dec.beta).view(1, -1, 3)
    for b in (1, 32):
        theta = splitmix_theta(b)
        med, fast = timed(lambda: inference(pipe, dec, dm_beta, theta), reps * 2)
        print(
            f"decode_inference B={b}: median {med * 1e3:.2f} ms (fastest {fast * 1e3:.2f}), "
            f"{b / med:.0f} meshes/s"
        )


if __name__ == "__main__":
    main()
