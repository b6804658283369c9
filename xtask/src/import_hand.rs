//! `cargo xtask import-hand`: the WebXR generic hand (MIT, `right.glb`) to the
//! reference hand-model directories `hand_model/` (Loop-subdivided then
//! decimated, high resolution) and `hand_model_low/` (the welded original mesh).
//!
//! The pipeline, in [`import_hand`]:
//! 1. read the skinned mesh and skin of the GLB (metres), convert to mm;
//! 2. map the 25 WebXR joints onto the 22 reference joints, add `thumb0`,
//!    build the rest frames (see [`skeleton`] for the convention);
//! 3. fold the skinning weights onto the reference joints;
//! 4. weld the UV seams, check the mesh is a closed genus-0 manifold, orient
//!    it outward;
//! 5. low variant = the welded mesh; high variant = two Loop levels;
//! 6. convert to [`dhm_model::files::HandModelFiles`], write, read back.

pub mod decimate;
pub mod glb;
pub mod mesh;
pub mod skeleton;
pub mod subdivide;

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result, ensure};
use glam::{DMat4, DVec3};

use dhm_model::files::{
    HandModelFiles, JOINT_NAME_PREFIX, read_hand_model_dir, write_hand_model_dir,
};
use mesh::{Quality, SkinnedMesh, Topology, WeldReport};
use skeleton::{JOINT_COUNT, REFERENCE_JOINT_NAMES, RestSkeleton};

/// Metres to millimetres.
pub const MM_PER_M: f64 = 1000.0;
/// Vertices closer than this are welded (mm; 1e-7 m).
pub const WELD_TOLERANCE_MM: f64 = 1e-4;
/// Loop subdivision levels of the high-resolution variant.
pub const HIGH_RES_LOOP_LEVELS: usize = 2;

/// Arguments of `cargo xtask import-hand`.
#[derive(Debug, Clone, clap::Args)]
pub struct ImportHandArgs {
    /// The WebXR generic-hand GLB to import (right hand).
    #[arg(long, default_value = "assets/webxr-generic-hand/right.glb")]
    pub glb: PathBuf,
    /// Output folder; `hand_model/` and `hand_model_low/` are written in it.
    #[arg(long, default_value = "assets")]
    pub out: PathBuf,
}

/// Facts about the source file, checked and reported.
#[derive(Debug, Clone)]
pub struct SourceReport {
    /// Stored (unwelded) vertex and triangle counts.
    pub stored_vertices: usize,
    /// Stored triangles.
    pub stored_triangles: usize,
    /// GLB joint names, in skin order.
    pub glb_joint_names: Vec<String>,
    /// Largest entry of `|world_from_joint_node - inverse(inverse bind matrix)|` (mm
    /// for translations, unitless for the 3x3 part).
    pub max_node_vs_bind_difference: f64,
    /// Largest entry of `|world_from_mesh_node - I|`.
    pub mesh_node_offset_from_identity: f64,
    /// Largest `|Σ w - 1|` of the stored weights, before renormalising.
    pub max_weight_sum_deviation: f64,
    /// Welding.
    pub weld: WeldReport,
    /// Whether the welded faces had to be flipped to face outward.
    pub flipped: bool,
}

/// One output variant: its mesh and measured numbers.
#[derive(Debug, Clone)]
pub struct Variant {
    /// The mesh (mm), reference joint indices in the weights.
    pub mesh: SkinnedMesh,
    /// Topology.
    pub topology: Topology,
    /// Triangle quality (mm, degrees).
    pub quality: Quality,
    /// Signed volume (mm³; positive = outward).
    pub signed_volume: f64,
}

impl Variant {
    fn measure(mesh: SkinnedMesh) -> Self {
        Variant {
            topology: mesh::topology(mesh.positions.len(), &mesh.faces),
            quality: mesh::quality(&mesh.positions, &mesh.faces),
            signed_volume: mesh::signed_volume(&mesh.positions, &mesh.faces),
            mesh,
        }
    }
}

/// Summary of point-to-surface distances (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceDistance {
    /// Largest distance.
    pub max: f64,
    /// Mean distance.
    pub mean: f64,
}

impl SurfaceDistance {
    fn of(d: &[f64]) -> Self {
        SurfaceDistance {
            max: d.iter().copied().fold(0.0, f64::max),
            mean: d.iter().sum::<f64>() / d.len().max(1) as f64,
        }
    }
}

/// Everything the importer produces.
#[derive(Debug, Clone)]
pub struct ImportedHand {
    /// Rest skeleton (mm), reference order.
    pub skeleton: RestSkeleton,
    /// Source checks.
    pub source: SourceReport,
    /// The welded original mesh.
    pub low: Variant,
    /// The Loop-subdivided mesh.
    pub high: Variant,
    /// Vertex and face counts after Loop subdivision, before decimation.
    pub loop_counts: (usize, usize),
    /// What the decimation of the high variant did.
    pub decimation: decimate::DecimateReport,
    /// Distances from the Loop-subdivided vertices to the decimated mesh (mm).
    pub loop_to_decimated: SurfaceDistance,
    /// Distances from the decimated vertices to the Loop-subdivided mesh (mm).
    pub decimated_to_loop: SurfaceDistance,
    /// Distances from the welded GLB vertices to the high variant (mm): Loop
    /// subdivision approximates, so the surface moves inward a little.
    pub glb_to_high: SurfaceDistance,
    /// The 15 largest GLB-vertex-to-high-mesh distances (mm), with the
    /// vertex's dominant joint, largest first.
    pub largest_glb_deviations: Vec<(f64, usize)>,
    /// The GLB's bind-pose vertex positions in mm, per stored vertex, and the
    /// welded vertex each maps to (for the bind-pose check).
    pub stored_positions_mm: Vec<DVec3>,
    /// Welded vertex of each stored vertex.
    pub welded_of_stored: Vec<u32>,
}

impl ImportedHand {
    /// Largest distance (mm) between a stored GLB vertex × 1000 and the
    /// low-variant template vertex it was welded into (0 = bind pose kept).
    pub fn max_bind_pose_offset_mm(&self) -> f64 {
        self.stored_positions_mm
            .iter()
            .zip(&self.welded_of_stored)
            .map(|(p, &w)| p.distance(self.low.mesh.positions[w as usize]))
            .fold(0.0, f64::max)
    }
}

/// The joint with the largest weight (ties: lowest id), as in the reference segmentation.
fn dominant_joint(row: &[(usize, f64)]) -> usize {
    row.iter()
        .fold(None, |best: Option<(usize, f64)>, &(j, w)| match best {
            Some((_, bw)) if bw >= w => best,
            _ => Some((j, w)),
        })
        .map_or(0, |(j, _)| j)
}

/// `mm_from_m · m · m_from_mm` for a transform in metres.
fn to_mm(m: DMat4) -> DMat4 {
    DMat4::from_scale(DVec3::splat(MM_PER_M)) * m * DMat4::from_scale(DVec3::splat(1.0 / MM_PER_M))
}

fn max_abs_entry(a: DMat4) -> f64 {
    a.to_cols_array().iter().fold(0.0, |m, e| m.max(e.abs()))
}

/// Runs the import pipeline on the bytes of a GLB (`source` names it in errors).
pub fn import_hand(glb_bytes: &[u8], source: &str) -> Result<ImportedHand> {
    // 1. Read, convert to mm.
    let glb = glb::read_glb(glb_bytes, source)?;
    let positions_mm: Vec<DVec3> = glb.positions.iter().map(|p| *p * MM_PER_M).collect();
    let bind_from_joint: Vec<DMat4> = glb.bind_from_joint.iter().copied().map(to_mm).collect();
    let max_node_vs_bind_difference = glb
        .world_from_joint_node
        .iter()
        .zip(&bind_from_joint)
        .map(|(node, bind)| max_abs_entry(to_mm(*node) - *bind))
        .fold(0.0, f64::max);

    // 2. Skeleton.
    let (skeleton, glb_to_reference) =
        skeleton::build_rest_skeleton(&glb.joint_names, &bind_from_joint)
            .with_context(|| format!("{source}: building the reference skeleton"))?;

    // 3. Weights onto reference joints.
    let (weights, max_weight_sum_deviation) =
        skeleton::fold_weights(&glb.influences, &glb_to_reference);

    // 4. Weld (glTF v points down, OBJ v up), orient outward.
    let uvs: Vec<[f64; 2]> = glb.uvs.iter().map(|&[u, v]| [u, 1.0 - v]).collect();
    let (mut welded, weld) = mesh::weld(
        &positions_mm,
        &uvs,
        &glb.triangles,
        &weights,
        WELD_TOLERANCE_MM,
    );
    let flipped = welded
        .orient_outward()
        .with_context(|| format!("{source}: the welded mesh"))?;
    let welded_of_stored = welded_index_of_stored(&positions_mm, &welded.positions);

    // 5. Variants.
    let mut high = welded.clone();
    for _ in 0..HIGH_RES_LOOP_LEVELS {
        high = subdivide::loop_subdivide(&high)?;
    }
    let loop_counts = (high.positions.len(), high.faces.len());
    let loop_mesh = high;
    let (high, decimation) = decimate::decimate(&loop_mesh, &decimate::DecimateConfig::default())?;
    let loop_to_decimated = SurfaceDistance::of(&mesh::distances_to_mesh(
        &loop_mesh.positions,
        &high.positions,
        &high.faces,
    ));
    let decimated_to_loop = SurfaceDistance::of(&mesh::distances_to_mesh(
        &high.positions,
        &loop_mesh.positions,
        &loop_mesh.faces,
    ));
    let glb_distances = mesh::distances_to_mesh(&welded.positions, &high.positions, &high.faces);
    let glb_to_high = SurfaceDistance::of(&glb_distances);
    let mut by_distance: Vec<usize> = (0..glb_distances.len()).collect();
    by_distance.sort_by(|&a, &b| {
        glb_distances[b]
            .total_cmp(&glb_distances[a])
            .then(a.cmp(&b))
    });
    let largest_glb_deviations = by_distance
        .iter()
        .take(15)
        .map(|&i| (glb_distances[i], dominant_joint(&welded.weights[i])))
        .collect();
    let source_report = SourceReport {
        stored_vertices: glb.positions.len(),
        stored_triangles: glb.triangles.len(),
        glb_joint_names: glb.joint_names.clone(),
        max_node_vs_bind_difference,
        mesh_node_offset_from_identity: max_abs_entry(glb.world_from_mesh_node - DMat4::IDENTITY),
        max_weight_sum_deviation,
        weld,
        flipped,
    };
    Ok(ImportedHand {
        skeleton,
        source: source_report,
        low: Variant::measure(welded),
        high: Variant::measure(high),
        loop_counts,
        decimation,
        loop_to_decimated,
        decimated_to_loop,
        glb_to_high,
        largest_glb_deviations,
        stored_positions_mm: positions_mm,
        welded_of_stored,
    })
}

/// For each stored vertex, the nearest welded vertex (brute force over a
/// sorted sweep is not needed at 1.4k vertices).
fn welded_index_of_stored(stored: &[DVec3], welded: &[DVec3]) -> Vec<u32> {
    stored
        .iter()
        .map(|p| {
            (0..welded.len())
                .min_by(|&a, &b| {
                    p.distance_squared(welded[a])
                        .total_cmp(&p.distance_squared(welded[b]))
                })
                .expect("welded mesh is not empty") as u32
        })
        .collect()
}

/// Row-major `[[f64; 4]; 4]` of a glam (column-major) matrix.
fn row_major(m: DMat4) -> [[f64; 4]; 4] {
    m.transpose().to_cols_array_2d()
}

/// The reference files of one variant: the mesh plus the rest skeleton.
///
/// `global_pose[j]` = the joint's rest frame (translation = joint position),
/// `global_pose_inv = inverse(global_pose)`, `local_pose[c] =
/// inverse(global_pose[parent]) · global_pose[c]` (root: its global pose).
pub fn to_hand_model_files(skeleton: &RestSkeleton, mesh: &SkinnedMesh) -> HandModelFiles {
    let global = &skeleton.model_from_joint;
    let local: Vec<DMat4> = (0..JOINT_COUNT)
        .map(|j| match skeleton.parents[j] {
            Some(p) => global[p].inverse() * global[j],
            None => global[j],
        })
        .collect();
    HandModelFiles {
        vertices: mesh.positions.iter().map(|p| p.to_array()).collect(),
        uvs: mesh.uvs.clone(),
        faces: mesh.faces.clone(),
        face_uvs: mesh.face_uvs.clone(),
        joint_names: REFERENCE_JOINT_NAMES
            .iter()
            .map(|n| format!("{JOINT_NAME_PREFIX}{n}"))
            .collect(),
        parents: skeleton.parents.clone(),
        skinning_weights: mesh.weights.clone(),
        local_pose: local.into_iter().map(row_major).collect(),
        global_pose: global.iter().copied().map(row_major).collect(),
        global_pose_inv: global.iter().map(|g| row_major(g.inverse())).collect(),
    }
}

/// Largest differences between a written-and-read model and the original:
/// (vertices mm, uvs, weights, pose entries). Errors if the integer data differ.
fn compare_read_back(written: &HandModelFiles, read: &HandModelFiles) -> Result<[f64; 4]> {
    ensure!(
        written.faces == read.faces && written.face_uvs == read.face_uvs,
        "read back: faces differ"
    );
    ensure!(
        written.joint_names == read.joint_names && written.parents == read.parents,
        "read back: skeleton differs"
    );
    ensure!(
        written.vertices.len() == read.vertices.len() && written.uvs.len() == read.uvs.len(),
        "read back: vertex or uv count differs"
    );
    let max_diff = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
    };
    let flat3 = |v: &[[f64; 3]]| v.iter().flatten().copied().collect::<Vec<_>>();
    let flat2 = |v: &[[f64; 2]]| v.iter().flatten().copied().collect::<Vec<_>>();
    let flat_pose = |m: &HandModelFiles| {
        [&m.local_pose, &m.global_pose, &m.global_pose_inv]
            .into_iter()
            .flatten()
            .flatten()
            .flatten()
            .copied()
            .collect::<Vec<_>>()
    };
    Ok([
        max_diff(&flat3(&written.vertices), &flat3(&read.vertices)),
        max_diff(&flat2(&written.uvs), &flat2(&read.uvs)),
        max_diff(&written.dense_weights(), &read.dense_weights()),
        max_diff(&flat_pose(written), &flat_pose(read)),
    ])
}

/// `cargo xtask import-hand`.
pub fn run(args: &ImportHandArgs) -> Result<()> {
    let bytes =
        std::fs::read(&args.glb).with_context(|| format!("reading {}", args.glb.display()))?;
    let hand = import_hand(&bytes, &args.glb.display().to_string())?;
    for (name, variant) in [(HIGH_RES_DIR, &hand.high), (LOW_RES_DIR, &hand.low)] {
        let dir = args.out.join(name);
        let files = to_hand_model_files(&hand.skeleton, &variant.mesh);
        write_hand_model_dir(&dir, &files).with_context(|| format!("writing {}", dir.display()))?;
        let read =
            read_hand_model_dir(&dir).with_context(|| format!("reading back {}", dir.display()))?;
        let read_back = compare_read_back(&files, &read)?;
        ensure!(
            read_back[0] < 1e-9
                && read_back[1] < 1e-12
                && read_back[2] < 1e-12
                && read_back[3] < 1e-12,
            "{}: read-back differs from what was written: {read_back:?}",
            dir.display()
        );
        let readme = readme(name, variant, &hand, read_back);
        std::fs::write(dir.join("README.md"), readme)
            .with_context(|| format!("writing {}/README.md", dir.display()))?;
        println!("{}", summary_line(name, variant));
    }
    println!(
        "bind pose: max |GLB vertex x 1000 - low template vertex| = {:e} mm",
        hand.max_bind_pose_offset_mm()
    );
    println!(
        "decimation: {:?} (Loop result {:?})",
        hand.decimation, hand.loop_counts
    );
    println!(
        "surface distances (max/mean mm): loop->decimated {:?}, decimated->loop {:?}, glb->high {:?}",
        hand.loop_to_decimated, hand.decimated_to_loop, hand.glb_to_high
    );
    Ok(())
}

/// Directory name of the high-resolution variant.
pub const HIGH_RES_DIR: &str = "hand_model";
/// Directory name of the low-resolution variant.
pub const LOW_RES_DIR: &str = "hand_model_low";

fn summary_line(name: &str, v: &Variant) -> String {
    format!(
        "{name}: {} vertices, {} faces, {} uvs, genus {:?}, min angle {:.2} deg, edge mean {:.3} / p99 {:.3} / max {:.3} mm, volume {:.0} mm^3",
        v.mesh.positions.len(),
        v.mesh.faces.len(),
        v.mesh.uvs.len(),
        v.topology.genus(),
        v.quality.min_angle_deg,
        v.quality.mean_edge,
        v.quality.p99_edge,
        v.quality.max_edge,
        v.signed_volume
    )
}

/// Flexion check: for the `*2` joint of each finger and `thumb2`, the tip's
/// displacement under a +0.5 rad local-z rotation, projected on the palm
/// normal (mm; positive = toward the palm side). Thumb last.
pub fn flexion_check(skeleton: &RestSkeleton) -> Vec<(&'static str, f64)> {
    let n = skeleton::palm_normal(
        &(0..JOINT_COUNT)
            .map(|j| skeleton.position(j))
            .collect::<Vec<_>>(),
    );
    [7, 11, 15, 19, 2]
        .into_iter()
        .map(|j| {
            let d = skeleton::tip_displacement_for_z_rotation(skeleton, j, 0.5);
            (REFERENCE_JOINT_NAMES[j], d.dot(n))
        })
        .collect()
}

/// The README of one output directory (deterministic: only measured numbers).
fn readme(name: &str, v: &Variant, hand: &ImportedHand, read_back: [f64; 4]) -> String {
    let mut s = String::new();
    let t = &v.topology;
    let q = &v.quality;
    let src = &hand.source;
    let title = if name == HIGH_RES_DIR {
        "high resolution"
    } else {
        "low resolution"
    };
    let how = if name == HIGH_RES_DIR {
        let d = &hand.decimation;
        let c = decimate::DecimateConfig::default();
        format!(
            "the welded GLB mesh after {HIGH_RES_LOOP_LEVELS} levels of Loop subdivision (Loop 1987 weights; \
             skinning weights pushed through the same stencils; UVs linear per face corner, seams kept), \
             {} vertices / {} triangles, then decimated by quadric-error edge collapse to {} vertices \
             ({} collapses; cost = area-weighted quadric error + {} · edge length⁴, so short edges go \
             first; the new vertex lies on the collapsed edge and its weights and UV are interpolated \
             with the same parameter; the {} UV-seam vertices stay fixed; a collapse is refused if it \
             breaks the link condition, raises a valence above {}, turns a face normal by more than {}° \
             or creates an angle below min({}°, the smallest angle it replaces): {} refusals).\n\n\
             Surface distances (mm, max / mean): Loop vertices to the decimated mesh {:.3} / {:.4}; \
             decimated vertices to the Loop mesh {:.1e} / {:.1e}; original GLB vertices to this mesh \
             {:.2} / {:.2} (Loop subdivision approximates and rounds the coarse mesh's sharp features; \
             the {} largest of these distances, {:.2}-{:.2} mm, are on vertices skinned mostly to {}).",
            hand.loop_counts.0,
            hand.loop_counts.1,
            v.mesh.positions.len(),
            d.collapses,
            c.length_weight,
            d.seam_vertices,
            c.max_valence,
            c.max_normal_change_deg,
            c.min_angle_deg,
            d.refused,
            hand.loop_to_decimated.max,
            hand.loop_to_decimated.mean,
            hand.decimated_to_loop.max,
            hand.decimated_to_loop.mean,
            hand.glb_to_high.max,
            hand.glb_to_high.mean,
            hand.largest_glb_deviations.len(),
            hand.largest_glb_deviations.last().map_or(0.0, |d| d.0),
            hand.largest_glb_deviations.first().map_or(0.0, |d| d.0),
            {
                let mut joints: Vec<&str> = hand
                    .largest_glb_deviations
                    .iter()
                    .map(|d| REFERENCE_JOINT_NAMES[d.1])
                    .collect();
                joints.sort_unstable();
                joints.dedup();
                joints.join(", ")
            },
        )
    } else {
        "the welded GLB mesh itself (UV seams welded, nothing else changed).".to_string()
    };
    let weights_per_vertex = v.mesh.weights.iter().map(Vec::len).max().unwrap_or(0);
    let _ = writeln!(s, "# Template hand model ({title})\n");
    let _ = writeln!(
        s,
        "Generated by `cargo xtask import-hand` from `../webxr-generic-hand/right.glb` (WebXR \
         generic hand, `@webxr-input-profiles/assets` 1.0.20; MIT licence, see \
         [`../webxr-generic-hand/LICENSE.md`](../webxr-generic-hand/LICENSE.md) and `SOURCE.md`). \
         Do not edit by hand: rerun the command (the output is deterministic).\n"
    );
    let _ = writeln!(s, "Mesh: {how}\n");
    let _ = writeln!(s, "## Counts and quality\n");
    let _ = writeln!(s, "| quantity | value |\n|---|---|");
    let _ = writeln!(s, "| vertices | {} |", v.mesh.positions.len());
    let _ = writeln!(s, "| triangles | {} |", v.mesh.faces.len());
    let _ = writeln!(s, "| texture coordinates (`vt`) | {} |", v.mesh.uvs.len());
    let _ = writeln!(s, "| edges | {} |", t.edges);
    let _ = writeln!(
        s,
        "| boundary / non-manifold / inconsistently oriented edges | {} / {} / {} |",
        t.boundary_edges, t.non_manifold_edges, t.inconsistently_oriented_edges
    );
    let _ = writeln!(s, "| non-manifold vertices | {} |", t.non_manifold_vertices);
    let _ = writeln!(s, "| connected components | {} |", t.components);
    let _ = writeln!(
        s,
        "| V - E + F | {} (genus {}) |",
        t.euler_characteristic(),
        t.genus().map_or("n/a".into(), |g| g.to_string())
    );
    let _ = writeln!(
        s,
        "| signed volume | {:.1} mm³ (> 0: faces counter-clockwise seen from outside) |",
        v.signed_volume
    );
    let _ = writeln!(
        s,
        "| min / max triangle angle | {:.2}° / {:.2}° |",
        q.min_angle_deg, q.max_angle_deg
    );
    let _ = writeln!(
        s,
        "| min / mean / 99th percentile / max edge length | {:.3} / {:.3} / {:.3} / {:.3} mm |",
        q.min_edge, q.mean_edge, q.p99_edge, q.max_edge
    );
    let _ = writeln!(s, "| max influences per vertex | {weights_per_vertex} |");
    let _ = writeln!(
        s,
        "| read-back max difference (vertices mm, uvs, weights, pose entries) | {:.1e}, {:.1e}, {:.1e}, {:.1e} |\n",
        read_back[0], read_back[1], read_back[2], read_back[3]
    );
    let _ = writeln!(s, "## Source checks\n");
    let _ = writeln!(
        s,
        "- GLB: {} stored vertices, {} triangles, {} skin joints; welding at {WELD_TOLERANCE_MM} mm \
         (1e-7 m) gives {} vertices (largest merge distance {:.1e} mm, largest weight difference \
         between merged vertices {:.1e}); faces flipped to face outward: {}.",
        src.stored_vertices,
        src.stored_triangles,
        src.glb_joint_names.len(),
        src.weld.welded_vertices,
        src.weld.max_merge_distance,
        src.weld.max_merged_weight_difference,
        if src.flipped { "yes" } else { "no" }
    );
    let _ = writeln!(
        s,
        "- Bind pose: joint rest transforms are `inverse(inverseBindMatrix)`; they agree with the \
         joint nodes' world transforms to {:.1e} (largest matrix entry difference, mm for \
         translations). The mesh node's world transform differs from identity by {:.1e} (glTF \
         ignores it for skinned meshes). Template vertices = GLB positions × 1000 (mm).",
        src.max_node_vs_bind_difference, src.mesh_node_offset_from_identity
    );
    let _ = writeln!(
        s,
        "- Stored weights: largest |Σw - 1| before renormalising {:.1e}; rows renormalised to sum 1.",
        src.max_weight_sum_deviation
    );
    let _ = writeln!(
        s,
        "- Low variant: largest distance between a GLB vertex × 1000 and its template vertex {:.1e} mm.\n",
        hand.max_bind_pose_offset_mm()
    );
    let _ = writeln!(s, "## Joint mapping (reference <- WebXR)\n");
    let _ = writeln!(
        s,
        "| id | reference joint | position from | skinning weight from |\n|---|---|---|---|"
    );
    for j in 0..JOINT_COUNT {
        let position = skeleton::webxr_source_of(j).map_or_else(
            || {
                format!(
                    "{:.0}% along wrist -> thumb-metacarpal",
                    100.0 * skeleton::THUMB0_FRACTION
                )
            },
            |n| format!("`{n}`"),
        );
        let from: Vec<String> = skeleton::expected_webxr_joint_names()
            .into_iter()
            .filter(|n| skeleton::weight_target_of(n) == Some(j))
            .map(|n| format!("`{n}`"))
            .collect();
        let from = if from.is_empty() {
            "none (zero weight)".to_string()
        } else {
            from.join(", ")
        };
        let _ = writeln!(
            s,
            "| {j} | `{JOINT_NAME_PREFIX}{}` | {position} | {from} |",
            REFERENCE_JOINT_NAMES[j]
        );
    }
    let _ = writeln!(
        s,
        "\n`thumb0` (not in the WebXR skeleton) sits at {:.0}% of the way from the wrist to the thumb \
         CMC joint (`thumb-metacarpal` = `thumb1`); it carries no skinning weight, so its 3 DOF move \
         the whole thumb rigidly from there.\n",
        100.0 * skeleton::THUMB0_FRACTION
    );
    let _ = writeln!(s, "## Joint frames and flexion sign\n");
    let _ = writeln!(
        s,
        "`global_pose[j]` rotation columns are the joint's local axes in model space; its \
         translation is the joint's rest position. For every joint but the wrist: `x` points along \
         the bone toward the child joint (tips copy their parent's frame), `y` toward the volar \
         (palm) side -- the GLB joint's `-Y` axis (WebXR: `+Y` out of the back of the hand) made \
         orthogonal to `x` -- and `z = x × y` (the flexion axis; for the fingers it points radially, \
         toward the thumb). Wrist: `x` toward `middle1`, `y` = palm normal made orthogonal to `x`, \
         `z = x × y` (toward the thumb side). `thumb0` uses the thumb-metacarpal's volar axis.\n"
    );
    let _ = writeln!(
        s,
        "**Positive rotation about local z flexes** (moves the child toward the palm side) for all \
         four fingers and the thumb. With `G_c = G_p · L_c · R`, `R = Rz · Ry · Rx`, +0.5 rad about \
         z at the joint moves the chain's tip along the palm normal \
         `n = (index1 - wrist) × (pinky1 - wrist)` (right hand, pointing out of the palm) by:\n"
    );
    let _ = writeln!(
        s,
        "| joint rotated | tip displacement · n (mm) |\n|---|---|"
    );
    for (joint, d) in flexion_check(&hand.skeleton) {
        let _ = writeln!(s, "| `{joint}` | {d:+.2} |");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec4;
    use std::sync::OnceLock;

    const GLB: &[u8] = include_bytes!("../../assets/webxr-generic-hand/right.glb");

    fn hand() -> &'static ImportedHand {
        static HAND: OnceLock<ImportedHand> = OnceLock::new();
        HAND.get_or_init(|| import_hand(GLB, "right.glb").expect("import succeeds"))
    }

    fn mat(m: &[[f64; 4]; 4]) -> DMat4 {
        DMat4::from_cols_array_2d(m).transpose()
    }

    #[test]
    fn source_facts_are_as_expected() {
        let s = &hand().source;
        assert_eq!((s.stored_vertices, s.stored_triangles), (1360, 2314));
        assert_eq!(s.weld.welded_vertices, 1159);
        assert_eq!(s.glb_joint_names.len(), 25);
        // Bind matrices and node transforms agree to f32 round-off (tolerance 1e-3 mm / 1e-3).
        assert!(
            s.max_node_vs_bind_difference < 1e-3,
            "{}",
            s.max_node_vs_bind_difference
        );
        // Stored weights sum to 1 to f32 precision (tolerance 1e-5).
        assert!(s.max_weight_sum_deviation < 1e-5);
    }

    #[test]
    fn imported_meshes_are_closed_outward_genus_zero() {
        for (name, v, range) in [
            ("low", &hand().low, 800..=1200),
            ("high", &hand().high, 12_000..=19_000),
        ] {
            let t = v.topology;
            assert!(t.is_closed_oriented_manifold(), "{name}: {t:?}");
            assert_eq!(t.genus(), Some(0), "{name}: {t:?}");
            assert_eq!(
                (t.components, t.used_vertices),
                (1, v.mesh.positions.len()),
                "{name}"
            );
            assert!(v.signed_volume > 0.0, "{name}: faces point inward");
            assert!(
                range.contains(&v.mesh.positions.len()),
                "{name}: {} vertices",
                v.mesh.positions.len()
            );
            assert!(
                v.quality.min_angle_deg > 1.0,
                "{name}: sliver {}",
                v.quality.min_angle_deg
            );
            // A hand is ~150-250 mm long and ~2e5-6e5 mm³.
            assert!(
                (2e5..6e5).contains(&v.signed_volume),
                "{name}: volume {}",
                v.signed_volume
            );
        }
        // Loop shrinks a little; decimation moves the surface by well under a millimetre.
        let h = hand();
        assert!((h.high.signed_volume / h.low.signed_volume - 1.0).abs() < 0.05);
        assert!(
            h.glb_to_high.mean < 1.0 && h.glb_to_high.max < 5.0,
            "{:?}",
            h.glb_to_high
        );
        assert!(h.loop_to_decimated.max < 1.0, "{:?}", h.loop_to_decimated);
        // The Loop mesh's smallest angle is 11.36°; a collapse never creates an
        // angle below min(20°, the smallest angle it replaces).
        assert!(h.high.quality.min_angle_deg >= 11.0, "{:?}", h.high.quality);
    }

    #[test]
    fn weights_are_convex_and_avoid_tips_and_thumb0() {
        for v in [&hand().low, &hand().high] {
            for (i, row) in v.mesh.weights.iter().enumerate() {
                let sum: f64 = row.iter().map(|(_, w)| w).sum();
                // Tolerance 1e-12: renormalised in f64.
                assert!((sum - 1.0).abs() < 1e-12, "vertex {i}: sum {sum}");
                for &(j, w) in row {
                    assert!(
                        w > 0.0 && !matches!(j, 0 | 4 | 5 | 9 | 13 | 17),
                        "vertex {i}: joint {j} weight {w}"
                    );
                }
            }
        }
    }

    #[test]
    fn joint_frames_are_rotations_with_x_toward_the_child() {
        let skel = &hand().skeleton;
        for j in 0..JOINT_COUNT {
            let g = skel.model_from_joint[j];
            let r = glam::DMat3::from_mat4(g);
            // Tolerance 1e-12: built orthonormal in f64.
            assert!(
                (r.transpose() * r - glam::DMat3::IDENTITY)
                    .abs()
                    .to_cols_array()
                    .iter()
                    .all(|e| *e < 1e-12)
            );
            assert!((r.determinant() - 1.0).abs() < 1e-12);
            if let Some(c) =
                (0..JOINT_COUNT).find(|&c| skel.parents[c] == Some(j) && j != skeleton::WRIST)
            {
                let bone = (skel.position(c) - skel.position(j)).normalize();
                assert!(r.x_axis.dot(bone) > 1.0 - 1e-12, "joint {j}");
            }
        }
        // thumb0 lies on the wrist -> thumb1 segment at THUMB0_FRACTION.
        let expected = skel
            .position(skeleton::WRIST)
            .lerp(skel.position(skeleton::THUMB1), skeleton::THUMB0_FRACTION);
        assert!(skel.position(skeleton::THUMB0).distance(expected) < 1e-9);
    }

    #[test]
    fn positive_z_rotation_flexes_toward_the_palm() {
        let skel = &hand().skeleton;
        let p: Vec<DVec3> = (0..JOINT_COUNT).map(|j| skel.position(j)).collect();
        let n = skeleton::palm_normal(&p);
        // Right hand: the palm normal points to the side the thumb tip is on
        // in this relaxed pose, and index -> pinky runs along x × n's opposite.
        assert!(
            (p[0] - p[skeleton::WRIST]).dot(n) > 0.0,
            "thumb tip not on the palm side"
        );
        for (joint, along_n) in flexion_check(skel) {
            assert!(
                along_n > 1.0,
                "{joint}: +0.5 rad moves the tip {along_n} mm along the palm normal"
            );
        }
        // Also the distal joints, and negative angles extend (away from the palm).
        for j in [6, 10, 14, 18, 1] {
            let flex = skeleton::tip_displacement_for_z_rotation(skel, j, 0.5).dot(n);
            let extend = skeleton::tip_displacement_for_z_rotation(skel, j, -0.5).dot(n);
            assert!(
                flex > 0.0 && extend < 0.0,
                "joint {j}: flex {flex}, extend {extend}"
            );
        }
        // The thumb tip, flexed at thumb2, gets closer to the palm centre.
        let centre = (p[8] + p[12] + p[16] + p[20] + p[skeleton::WRIST]) / 5.0;
        let moved = p[0] + skeleton::tip_displacement_for_z_rotation(skel, 2, 0.5);
        assert!(moved.distance(centre) < p[0].distance(centre) - 1.0);
    }

    #[test]
    fn bind_pose_is_unchanged() {
        let h = hand();
        for v in [&h.low, &h.high] {
            let files = to_hand_model_files(&h.skeleton, &v.mesh);
            files.validate().expect("valid hand model");
            // Rest FK from local poses: G_root = global_pose[root], G_c = G_p L_c.
            let mut g = vec![DMat4::IDENTITY; JOINT_COUNT];
            for j in (0..JOINT_COUNT).rev() {
                g[j] = match files.parents[j] {
                    Some(p) => g[p] * mat(&files.local_pose[j]),
                    None => mat(&files.global_pose[j]),
                };
            }
            for j in 0..JOINT_COUNT {
                let t = g[j] * mat(&files.global_pose_inv[j]);
                // Tolerance 1e-9 (entries, mm for translations): f64 chains of 5 products.
                let err = max_abs_entry(t - DMat4::IDENTITY);
                assert!(err < 1e-9, "joint {j}: G · G_inv differs from I by {err}");
                assert!(
                    max_abs_entry(
                        mat(&files.global_pose[j]) * mat(&files.global_pose_inv[j])
                            - DMat4::IDENTITY
                    ) < 1e-12
                );
            }
            // LBS at zero rotation reproduces the template.
            let skinned: Vec<DVec3> = files
                .vertices
                .iter()
                .zip(&files.skinning_weights)
                .map(|(x, row)| {
                    let x = DVec4::new(x[0], x[1], x[2], 1.0);
                    row.iter()
                        .map(|&(j, w)| w * (g[j] * mat(&files.global_pose_inv[j]) * x))
                        .sum::<DVec4>()
                        .truncate()
                })
                .collect();
            for (i, (s, x)) in skinned.iter().zip(&files.vertices).enumerate() {
                assert!(
                    s.distance(DVec3::from(*x)) < 1e-6,
                    "vertex {i} moved in the bind pose"
                );
            }
        }
        // Low variant: every stored GLB vertex × 1000 is a template vertex (1e-6 mm).
        for (i, (p, &w)) in h
            .stored_positions_mm
            .iter()
            .zip(&h.welded_of_stored)
            .enumerate()
        {
            assert!(
                p.distance(h.low.mesh.positions[w as usize]) < 1e-6,
                "stored vertex {i}"
            );
        }
        let glb = glb::read_glb(GLB, "right.glb").unwrap();
        for (p, &w) in glb.positions.iter().zip(&h.welded_of_stored) {
            assert!((*p * 1000.0).distance(h.low.mesh.positions[w as usize]) < 1e-6);
        }
    }

    #[test]
    fn committed_assets_match_a_fresh_import() {
        // Also checks determinism: the committed files were written by an
        // earlier run, so equal bytes mean a rerun reproduces them.
        let h = hand();
        let scratch = tempfile::tempdir().unwrap();
        let out = scratch.path().to_path_buf();
        let assets = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets");
        for (name, v) in [(HIGH_RES_DIR, &h.high), (LOW_RES_DIR, &h.low)] {
            let dir = out.join(name);
            let files = to_hand_model_files(&h.skeleton, &v.mesh);
            write_hand_model_dir(&dir, &files).unwrap();
            let read = read_hand_model_dir(&dir).unwrap();
            let diff = compare_read_back(&files, &read).unwrap();
            assert!(diff.iter().all(|d| *d < 1e-9), "{name}: read-back {diff:?}");
            let readme_committed =
                std::fs::read_to_string(assets.join(name).join("README.md")).unwrap();
            assert!(
                readme(name, v, h, diff) == readme_committed,
                "{name}/README.md is stale; run `cargo xtask import-hand`"
            );
            for file in [
                "hand.obj",
                "skeleton.txt",
                "skinning_weight.txt",
                "local_pose.txt",
                "global_pose.txt",
                "global_pose_inv.txt",
            ] {
                let fresh = std::fs::read(dir.join(file)).unwrap();
                let committed = std::fs::read(assets.join(name).join(file)).unwrap_or_else(|e| {
                    panic!("{name}/{file}: {e}; run `cargo xtask import-hand`")
                });
                assert!(
                    fresh == committed,
                    "{name}/{file} is stale; run `cargo xtask import-hand`"
                );
            }
        }
    }
}
