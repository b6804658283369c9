//! Reading the skinned hand out of a binary glTF file, in f64 and metres.
//!
//! Only what the importer needs: one skinned triangle primitive (positions,
//! UVs, indices, up to four joint influences), the skin's joints with their
//! inverse bind matrices, and the world transforms of every joint node.

use anyhow::{Context, Result, bail, ensure};
use glam::{DMat4, DQuat, DVec3};

/// The skinned mesh of a GLB file, as stored (no welding, no remapping).
#[derive(Debug, Clone)]
pub struct GlbSkinnedMesh {
    /// Vertex positions in the skin's bind space, metres. `[V]`.
    pub positions: Vec<DVec3>,
    /// Texture coordinates (set 0), glTF convention (v down). `[V]`.
    pub uvs: Vec<[f64; 2]>,
    /// Triangles as vertex indices. `[F]`.
    pub triangles: Vec<[u32; 3]>,
    /// Per-vertex joint influences `(skin joint index, weight)`, as stored
    /// (zero weights dropped, no renormalisation). `[V]`.
    pub influences: Vec<Vec<(usize, f64)>>,
    /// Names of the skin's joints, in skin-joint order. `[J]`.
    pub joint_names: Vec<String>,
    /// `bind_from_joint` = inverse(inverse bind matrix), per skin joint. `[J]`.
    pub bind_from_joint: Vec<DMat4>,
    /// World transform of each skin joint's node in the file's scene. `[J]`.
    pub world_from_joint_node: Vec<DMat4>,
    /// World transform of the node that carries the skinned mesh.
    pub world_from_mesh_node: DMat4,
}

/// The local transform of a glTF node, built in f64 (quaternion renormalised).
fn node_local_transform(node: &gltf::Node) -> DMat4 {
    match node.transform() {
        gltf::scene::Transform::Matrix { matrix } => {
            DMat4::from_cols_array_2d(&matrix.map(|col| col.map(f64::from)))
        }
        gltf::scene::Transform::Decomposed {
            translation,
            rotation,
            scale,
        } => {
            let [x, y, z, w] = rotation.map(f64::from);
            DMat4::from_scale_rotation_translation(
                DVec3::from(scale.map(f64::from)),
                DQuat::from_xyzw(x, y, z, w).normalize(),
                DVec3::from(translation.map(f64::from)),
            )
        }
    }
}

/// Parses `bytes` (the content of the GLB file `source`, named in errors).
pub fn read_glb(bytes: &[u8], source: &str) -> Result<GlbSkinnedMesh> {
    let gltf = gltf::Gltf::from_slice(bytes)
        .with_context(|| format!("{source}: not a valid glTF/GLB file"))?;
    let document = gltf.document;
    let buffers = gltf::import_buffers(&document, None, gltf.blob)
        .with_context(|| format!("{source}: cannot load the buffers"))?;
    let get_buffer = |buffer: gltf::Buffer| buffers.get(buffer.index()).map(|data| &data.0[..]);

    // World transforms of all nodes, by walking the default scene's hierarchy.
    let scene = document
        .default_scene()
        .or_else(|| document.scenes().next())
        .with_context(|| format!("{source}: no scene"))?;
    let mut world_from_node: Vec<Option<DMat4>> = vec![None; document.nodes().len()];
    let mut stack: Vec<(gltf::Node, DMat4)> = scene.nodes().map(|n| (n, DMat4::IDENTITY)).collect();
    while let Some((node, world_from_parent)) = stack.pop() {
        let world = world_from_parent * node_local_transform(&node);
        world_from_node[node.index()] = Some(world);
        for child in node.children() {
            stack.push((child, world));
        }
    }

    // The one skinned mesh node.
    let mut skinned = document
        .nodes()
        .filter(|n| n.mesh().is_some() && n.skin().is_some());
    let mesh_node = skinned
        .next()
        .with_context(|| format!("{source}: no node with a skinned mesh"))?;
    ensure!(
        skinned.next().is_none(),
        "{source}: more than one skinned mesh node"
    );
    let mesh = mesh_node.mesh().expect("filtered on mesh().is_some()");
    let skin = mesh_node.skin().expect("filtered on skin().is_some()");
    let world_from_mesh_node = world_from_node[mesh_node.index()].with_context(|| {
        format!(
            "{source}: mesh node {:?} is not in the scene",
            mesh_node.name()
        )
    })?;

    let primitives: Vec<_> = mesh.primitives().collect();
    ensure!(
        primitives.len() == 1,
        "{source}: mesh {:?} has {} primitives, expected 1",
        mesh.name(),
        primitives.len()
    );
    let primitive = &primitives[0];
    ensure!(
        primitive.mode() == gltf::mesh::Mode::Triangles,
        "{source}: primitive mode {:?}, expected Triangles",
        primitive.mode()
    );
    let reader = primitive.reader(get_buffer);
    let positions: Vec<DVec3> = reader
        .read_positions()
        .with_context(|| format!("{source}: primitive has no POSITION"))?
        .map(|p| DVec3::from(p.map(f64::from)))
        .collect();
    let vertex_count = positions.len();
    let uvs: Vec<[f64; 2]> = reader
        .read_tex_coords(0)
        .with_context(|| format!("{source}: primitive has no TEXCOORD_0"))?
        .into_f32()
        .map(|t| t.map(f64::from))
        .collect();
    let indices: Vec<u32> = reader
        .read_indices()
        .with_context(|| format!("{source}: primitive has no indices"))?
        .into_u32()
        .collect();
    let joints: Vec<[u16; 4]> = reader
        .read_joints(0)
        .with_context(|| format!("{source}: primitive has no JOINTS_0"))?
        .into_u16()
        .collect();
    let weights: Vec<[f32; 4]> = reader
        .read_weights(0)
        .with_context(|| format!("{source}: primitive has no WEIGHTS_0"))?
        .into_f32()
        .collect();
    ensure!(
        reader.read_joints(1).is_none() && reader.read_weights(1).is_none(),
        "{source}: JOINTS_1/WEIGHTS_1 (more than 4 influences) are not supported"
    );
    for (field, len) in [
        ("TEXCOORD_0", uvs.len()),
        ("JOINTS_0", joints.len()),
        ("WEIGHTS_0", weights.len()),
    ] {
        ensure!(
            len == vertex_count,
            "{source}: {field} has {len} entries, POSITION has {vertex_count}"
        );
    }
    ensure!(
        indices.len().is_multiple_of(3),
        "{source}: index count {} is not a multiple of 3",
        indices.len()
    );
    if let Some(bad) = indices.iter().find(|&&i| i as usize >= vertex_count) {
        bail!("{source}: index {bad} out of range (vertex count {vertex_count})");
    }
    let triangles: Vec<[u32; 3]> = indices
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();

    let skin_joints: Vec<gltf::Node> = skin.joints().collect();
    let joint_names = skin_joints
        .iter()
        .map(|n| {
            n.name()
                .map(str::to_owned)
                .with_context(|| format!("{source}: skin joint node {} has no name", n.index()))
        })
        .collect::<Result<Vec<_>>>()?;
    let inverse_bind: Vec<DMat4> = skin
        .reader(get_buffer)
        .read_inverse_bind_matrices()
        .with_context(|| format!("{source}: skin has no inverseBindMatrices"))?
        .map(|m| DMat4::from_cols_array_2d(&m.map(|col| col.map(f64::from))))
        .collect();
    ensure!(
        inverse_bind.len() == skin_joints.len(),
        "{source}: {} inverse bind matrices for {} skin joints",
        inverse_bind.len(),
        skin_joints.len()
    );
    let bind_from_joint: Vec<DMat4> = inverse_bind.iter().map(DMat4::inverse).collect();
    let world_from_joint_node = skin_joints
        .iter()
        .map(|n| {
            world_from_node[n.index()]
                .with_context(|| format!("{source}: joint {:?} not in the scene", n.name()))
        })
        .collect::<Result<Vec<_>>>()?;

    let mut influences = Vec::with_capacity(vertex_count);
    for (v, (js, ws)) in joints.iter().zip(&weights).enumerate() {
        let mut row = Vec::with_capacity(4);
        for (&j, &w) in js.iter().zip(ws) {
            ensure!(
                w.is_finite() && w >= 0.0,
                "{source}: WEIGHTS_0[{v}] has an invalid weight {w}"
            );
            if w > 0.0 {
                ensure!(
                    (j as usize) < skin_joints.len(),
                    "{source}: JOINTS_0[{v}] names skin joint {j}, the skin has {}",
                    skin_joints.len()
                );
                row.push((j as usize, f64::from(w)));
            }
        }
        ensure!(
            !row.is_empty(),
            "{source}: vertex {v} has no joint influence"
        );
        influences.push(row);
    }

    Ok(GlbSkinnedMesh {
        positions,
        uvs,
        triangles,
        influences,
        joint_names,
        bind_from_joint,
        world_from_joint_node,
        world_from_mesh_node,
    })
}
