//! `local_pose.txt`, `global_pose.txt`, `global_pose_inv.txt`: a 4x4 rest
//! matrix per joint.

#[allow(unused_imports)]
use super::*;

pub(super) struct PoseData {
    pub(super) matrices: Vec<Mat4>,
    pub(super) lines: Vec<usize>,
}

pub(super) fn parse_pose(
    path: &Path,
    bytes: &[u8],
    joint_names: &[String],
    joint_ids: &HashMap<&str, usize>,
) -> Result<PoseData, HandModelError> {
    let mut matrices = vec![IDENTITY; joint_names.len()];
    let mut lines = vec![0usize; joint_names.len()];
    for_each_data_line(path, bytes, |line, tokens| {
        let name = tokens[0];
        if tokens.len() != 17 {
            return Err(HandModelError::parse(
                path,
                line,
                format!(
                    "expected a joint name and 16 matrix entries, found {} entries after {}",
                    tokens.len() - 1,
                    clip(name)
                ),
            ));
        }
        let Some(&j) = joint_ids.get(name) else {
            return Err(HandModelError::parse(
                path,
                line,
                format!("unknown joint {:?} (not in {SKELETON_FILE})", clip(name)),
            ));
        };
        if lines[j] != 0 {
            return Err(HandModelError::parse(
                path,
                line,
                format!("duplicate joint {name} (first at line {})", lines[j]),
            ));
        }
        for (k, token) in tokens[1..].iter().enumerate() {
            let (r, c) = (k / 4, k % 4);
            matrices[j][r][c] = parse_finite(path, line, token, &|| {
                format!("entry (row {r}, col {c}) of {name}")
            })?;
        }
        lines[j] = line;
        Ok(())
    })?;
    let missing: Vec<&str> = (0..joint_names.len())
        .filter(|&j| lines[j] == 0)
        .map(|j| joint_names[j].as_str())
        .collect();
    if !missing.is_empty() {
        return Err(HandModelError::invalid(
            path,
            None,
            format!("no matrix for joints {}", missing.join(", ")),
        ));
    }
    Ok(PoseData { matrices, lines })
}

pub(super) fn format_pose(model: &HandModelFiles, pose: &[Mat4], what: &str) -> String {
    let mut s = format!("# joint_name + 16 entries of the row-major 4x4 {what}, mm\n");
    for (j, m) in pose.iter().enumerate() {
        s.push_str(&model.joint_names[j]);
        s.push(' ');
        for x in m.iter().flatten() {
            s.push_str(&format_f64(*x));
            s.push(' ');
        }
        s.push('\n');
    }
    s
}
