"""Benchmark 'surface': eABOS reconstruction and the warm-started closest point against baselines.

Times, in one run and on the same queries (a smooth tip path sampled at 1 kHz over the patch):
the warm-started `closest_point` (hint from the previous call), the cold one (k-d tree start), a
k-d tree lookup of the nearest grid node, a numpy brute force over the grid nodes, and Drake's
`QueryObject.ComputeSignedDistanceToPoint` on the same surface as a mesh. Accuracy is measured
against a dense sampling (0.15 mm) of the same C1 surface. `--plot DIR` writes surface.png and
force_profile.png (eq 9 for several (F_m, d_F), as in the paper's Fig. 3).
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
from scipy.spatial import cKDTree

from vf_drake.bench import print_table, time_calls
from vf_drake.fixtures import force_magnitude
from vf_drake.surface import reconstruct, sample_patch
from vf_drake.surface.samples import dense_samples


def tip_path(surface, n: int, rate_hz: float = 1000.0, seed: int = 0) -> np.ndarray:
    """A smooth tip path (n, 3) in B over the patch: Lissajous in the plane, 3-25 mm above it,
    about 5 cm/s, sampled at `rate_hz`; it crosses the hull boundary now and then."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_hz
    c = surface.hull_uv.mean(axis=0)
    r = np.max(np.linalg.norm(surface.hull_uv - c, axis=1))
    w1, w2 = 0.9 + 0.2 * rng.random(), 1.3 + 0.2 * rng.random()
    uv = c + 0.8 * r * np.column_stack([np.sin(w1 * t), np.sin(w2 * t + 0.5)])
    h = surface._eval(uv)[:, 0] + 0.014 + 0.011 * np.sin(0.8 * t + 1.0)
    return surface._from_local(np.column_stack([uv, h]))


def write_slab_obj(surface, path: str, thickness: float = 0.005) -> int:
    """Write the surface as a closed thin slab (top = the surface inside the hull, bottom = the
    top shifted by `thickness` along -n of the plane, side walls) to an OBJ file; the closed
    manifold Drake's signed distance to a Mesh needs. Returns the number of triangles."""
    uv, faces, nb = surface._mesh_uv()
    top = surface.evaluate_unchecked(uv)
    bottom = top - thickness * surface.R_BP[:, 2]
    n = len(uv)
    V = np.vstack([top, bottom])
    sides = []
    for k in range(nb):  # boundary samples 0..nb-1, counter-clockwise seen from above
        a, b = k, (k + 1) % nb
        sides.append([a, b + n, b])
        sides.append([a, a + n, b + n])
    # orientation: outward normals (top up, bottom down, walls outward for a CCW boundary)
    F = np.vstack([faces, faces[:, ::-1] + n, np.array(sides)])
    e = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    c = V.mean(axis=0)
    out = np.einsum("ij,ij->i", e, V[F].mean(axis=1) - c)
    if np.mean(out < 0) > 0.5:  # all faces consistently inward: flip everything
        F = F[:, ::-1]
    with open(path, "w") as f:
        f.write("# vf-drake surface slab\n")
        for v in V:
            f.write(f"v {v[0]:.12g} {v[1]:.12g} {v[2]:.12g}\n")
        for t in F + 1:
            f.write(f"f {t[0]} {t[1]} {t[2]}\n")
    return len(F)


def drake_signed_distance(surface, tmpdir: str):
    """A callable p -> signed distance [m] from Drake's SceneGraph on the surface slab mesh."""
    from pydrake.geometry import GeometryInstance, Mesh, ProximityProperties, SceneGraph
    from pydrake.math import RigidTransform

    path = os.path.join(tmpdir, "surface_slab.obj")
    ntri = write_slab_obj(surface, path)
    sg = SceneGraph()
    source = sg.RegisterSource("vf_drake_surface")
    gid = sg.RegisterAnchoredGeometry(
        source, GeometryInstance(RigidTransform(), Mesh(path), "surface")
    )
    sg.AssignRole(source, gid, ProximityProperties())
    context = sg.CreateDefaultContext()
    query = sg.get_query_output_port().Eval(context)

    def signed_distance(p):
        r = query.ComputeSignedDistanceToPoint(p)
        return r[0].distance, r[0].p_GN

    signed_distance.keep_alive = (sg, context, query)
    return signed_distance, ntri


def run(*, queries: int = 5000, seed: int = 0, points: int = 33, plot_dir: str | None = None,
        drake: bool = True) -> dict:
    """Time the reconstruction of `points` control points (seed `seed`) and the closest-point
    queries along a `queries`-point tip path against the baselines (drake: Drake's signed distance
    too); plot_dir: write the figures there."""
    n_points = points

    points = sample_patch(n=n_points, seed=seed)
    t_rec = time_calls("reconstruct eABOS (33 points)", reconstruct, [(points,)] * 10, warmup=2)
    t_ct = time_calls(
        "reconstruct Clough-Tocher",
        lambda p: reconstruct(p, method="clough_tocher"),
        [(points,)] * 10,
        warmup=2,
    )
    surface = reconstruct(points)
    Q = tip_path(surface, queries, seed=seed)

    # The warm chain: hints of the previous call, as the LeafSystem keeps them in its state.
    hints, warm_cps = [], []
    hint = None
    for q in Q:
        hints.append(hint)
        cp = surface.closest_point(q, hint)
        warm_cps.append(cp)
        hint = cp.hint
    fallbacks = sum(c.global_search for c in warm_cps[1:])
    inside = float(np.mean([c.inside for c in warm_cps]))
    warm = time_calls("closest_point warm (hint)", surface.closest_point,
                      list(zip(Q[1:], hints[1:])), repeat=3)
    # The same warm chain on the Clough-Tocher reconstruction (same grid struct and search).
    ct = reconstruct(points, method="clough_tocher")
    ct_hints, hint = [], None
    for q in Q:
        ct_hints.append(hint)
        c = ct.closest_point(q, hint)
        hint = c.hint
    ct_fallbacks = sum(ct.closest_point(q, h).global_search for q, h in zip(Q[1:], ct_hints[1:]))
    warm_ct = time_calls("closest_point warm, Clough-Tocher", ct.closest_point,
                         list(zip(Q[1:], ct_hints[1:])), repeat=1)
    cold = time_calls("closest_point cold (k-d tree start)", surface.closest_point,
                      [(q,) for q in Q], repeat=1)
    nodes_B = surface.nodes[surface.node_inside]
    tree = cKDTree(nodes_B)
    kd = time_calls("k-d tree nearest grid node", tree.query, [(q,) for q in Q], repeat=1)

    def brute(q):
        d = nodes_B - q
        k = np.argmin(np.einsum("ij,ij->i", d, d))
        return nodes_B[k]

    bf = time_calls("numpy brute force over grid nodes", brute, [(q,) for q in Q], repeat=1)
    timings = [warm, cold, kd, bf, warm_ct]

    # Accuracy against the dense reference of the same surface.
    ref = dense_samples(surface)
    d_ref, _ = cKDTree(ref).query(Q, workers=-1)
    d_warm = np.array([c.distance for c in warm_cps])
    d_cold = np.array([surface.closest_point(q).distance for q in Q])
    d_kd = tree.query(Q)[0]
    acc = {
        "warm_max_abs_err_mm": float(np.max(np.abs(d_warm - d_ref)) * 1e3),
        "cold_max_abs_err_mm": float(np.max(np.abs(d_cold - d_ref)) * 1e3),
        "warm_vs_cold_max_mm": float(np.max(np.abs(d_warm - d_cold)) * 1e3),
        "kdtree_node_max_err_mm": float(np.max(np.abs(d_kd - d_ref)) * 1e3),
    }
    drake = {}
    if drake:
        try:
            with tempfile.TemporaryDirectory() as tmp:
                sdf, ntri = drake_signed_distance(surface, tmp)
                td = time_calls("Drake ComputeSignedDistanceToPoint", sdf, [(q,) for q in Q],
                                repeat=1)
                d_dr = np.array([sdf(q)[0] for q in Q])
            timings.append(td)
            drake = {
                "triangles": ntri,
                "max_abs_err_mm": float(np.max(np.abs(np.abs(d_dr) - d_ref)) * 1e3),
                "median_abs_err_mm": float(np.median(np.abs(np.abs(d_dr) - d_ref)) * 1e3),
                "all_positive": bool(np.all(d_dr > 0)),
            }
        except Exception as e:  # report, never fail the benchmark on the baseline
            drake = {"error": f"{type(e).__name__}: {e}"}

    print(f"\n{surface!r}")
    print_table("Reconstruction", [t_rec, t_ct])
    print_table(f"Closest point, {len(Q)} queries on a 1 kHz tip path (ratio to warm)", timings,
                reference=warm)
    print(f"\n  warm calls that fell back to the global search: {fallbacks} of {len(Q) - 1}; "
          f"closest point inside the hull for {inside:.0%} of the path (else on its boundary)")
    print(f"  Clough-Tocher surface: {ct_fallbacks} warm calls fell back to the global search")
    print("  accuracy against a dense 0.15 mm sampling of the same surface (|distance error|):")
    for k, v in acc.items():
        print(f"    {k:28s} {v:10.5f}")
    if drake:
        print(f"  Drake (closed slab mesh, OBJ as Mesh): {drake}")
    targets = {
        "warm_median_le_20us": warm.median <= 20e-6,
        "warm_p99_le_50us": warm.p99 <= 50e-6,
        "accuracy_le_0.01mm": acc["warm_max_abs_err_mm"] <= 0.01,
    }
    print(f"  targets: {targets}")

    result = {
        "surface": {
            "points": int(len(points)),
            "grid": list(surface.shape),
            "step_mm": surface.step[0] * 1e3,
            "max_residual_mm": float(np.max(np.abs(surface.residuals)) * 1e3),
        },
        "reconstruct": t_rec.as_dict(),
        "reconstruct_clough_tocher": t_ct.as_dict(),
        "warm": warm.as_dict(),
        "cold": cold.as_dict(),
        "kdtree_node": kd.as_dict(),
        "brute_force_nodes": bf.as_dict(),
        "warm_fallbacks": int(fallbacks),
        "warm_clough_tocher": warm_ct.as_dict(),
        "warm_clough_tocher_fallbacks": int(ct_fallbacks),
        "path_inside_fraction": inside,
        "accuracy": acc,
        "targets": targets,
    }
    if len(timings) > 5:
        result["drake_signed_distance"] = timings[5].as_dict()
    if drake:
        result["drake"] = drake
    if plot_dir:
        os.makedirs(plot_dir, exist_ok=True)
        result["figures"] = plot(surface, Q, plot_dir)
        print(f"  figures: {result['figures']}")
    return result


def plot(surface, path_B, out_dir: str) -> list[str]:
    """Write surface.png (surface, control points, hull, a tip path) and force_profile.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    V, F = surface.mesh()
    P = surface.control_points
    bnd = surface.boundary_curve()
    fig = plt.figure(figsize=(12, 5.2))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    mm = 1e3
    ax.plot_trisurf(V[:, 0] * mm, V[:, 1] * mm, V[:, 2] * mm, triangles=F, cmap="viridis",
                    linewidth=0, antialiased=True, alpha=0.85)
    ax.scatter(P[:, 0] * mm, P[:, 1] * mm, P[:, 2] * mm, c="r", s=18, depthshade=False,
               label=f"{len(P)} control points")
    ax.plot(bnd[:, 0] * mm, bnd[:, 1] * mm, bnd[:, 2] * mm, "k-", lw=1.5, label="hull boundary")
    ax.set_xlabel("x_B [mm]")
    ax.set_ylabel("y_B [mm]")
    ax.set_zlabel("z_B [mm]")
    ax.set_box_aspect((1, 1, 0.35))
    ax.view_init(elev=28, azim=-60)
    ax.set_title(f"eABOS surface ({surface.shape[0]}x{surface.shape[1]} grid, C1 bicubic)")
    ax.legend(loc="upper left", fontsize=8)

    ax2 = fig.add_subplot(1, 2, 2)
    uvP = surface.to_plane(P)
    S, T = np.meshgrid(surface.grid_s, surface.grid_t, indexing="ij")
    uvm, tri, _ = surface._mesh_uv()
    hm = surface._eval(uvm)[:, 0]
    cs = ax2.tricontourf(uvm[:, 0] * mm, uvm[:, 1] * mm, tri, hm * mm, levels=20, cmap="viridis")
    fig.colorbar(cs, ax=ax2, label="height above reference plane [mm]")
    ax2.plot(S[~surface.node_inside] * mm, T[~surface.node_inside] * mm, ".", color="0.8", ms=2)
    hull = np.vstack([surface.hull_uv, surface.hull_uv[:1]])
    ax2.plot(hull[:, 0] * mm, hull[:, 1] * mm, "k-", lw=1.5, label="convex hull")
    ax2.plot(uvP[:, 0] * mm, uvP[:, 1] * mm, "r.", ms=8, label="control points")
    pp = surface.to_plane(path_B[:: max(1, len(path_B) // 2000)])
    ax2.plot(pp[:, 0] * mm, pp[:, 1] * mm, "m-", lw=1.0, label="benchmark tip path")
    ax2.set_aspect("equal")
    ax2.set_xlabel("s (reference plane) [mm]")
    ax2.set_ylabel("t (reference plane) [mm]")
    ax2.set_title("grid struct in the reference plane\n(grey: grid nodes outside the hull)")
    ax2.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    f1 = os.path.join(out_dir, "surface.png")
    fig.savefig(f1, dpi=110)
    plt.close(fig)
    files.append(f1)

    fig, ax = plt.subplots(figsize=(7, 4.2))
    d = np.linspace(0, 0.3, 1201)
    for f_max, d_f in ((4.0, 0.04), (2.0, 0.02), (6.0, 0.06), (3.0, 0.08)):
        lab = f"F_m = {f_max:g} N, d_F = {d_f * 1e3:g} mm"
        if (f_max, d_f) == (4.0, 0.04):
            lab += " (experiments)"
        (line,) = ax.plot(d * 1e3, force_magnitude(d, f_max, d_f), lw=2, label=lab)
        ax.plot([d_f * 1e3], [f_max], "o", color=line.get_color())
        ax.plot([3.4 * d_f * 1e3], [force_magnitude(3.4 * d_f, f_max, d_f)], "x",
                color=line.get_color())
    ax.set_xlabel("distance from the surface delta [mm]")
    ax.set_ylabel("feedback force f(delta) [N]")
    ax.set_title("Eq (9): f = 4 d_F^3 F_m delta / (3 d_F^4 + delta^4)   (o: peak, x: 3.4 d_F)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    f2 = os.path.join(out_dir, "force_profile.png")
    fig.savefig(f2, dpi=110)
    plt.close(fig)
    files.append(f2)
    return files


__all__ = ["run", "plot", "tip_path", "write_slab_obj",
           "drake_signed_distance"]
