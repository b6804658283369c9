//! `skinning_weight.txt`: the skinning weights of every vertex.

#[allow(unused_imports)]
use super::*;

pub(super) struct WeightData {
    pub(super) rows: Vec<Vec<(usize, f64)>>,
    pub(super) lines: Vec<usize>,
}

pub(super) fn parse_skinning_weights(
    path: &Path,
    bytes: &[u8],
    vertex_count: usize,
    joint_ids: &HashMap<&str, usize>,
) -> Result<WeightData, HandModelError> {
    let mut rows = vec![Vec::new(); vertex_count];
    let mut lines = vec![0usize; vertex_count];
    for_each_data_line(path, bytes, |line, tokens| {
        let v: usize = tokens[0].parse().map_err(|_| {
            HandModelError::parse(
                path,
                line,
                format!(
                    "vertex id `{}` is not a non-negative integer",
                    clip(tokens[0])
                ),
            )
        })?;
        if v >= vertex_count {
            return Err(HandModelError::parse(
                path,
                line,
                format!("vertex id {v} is out of range: {OBJ_FILE} has {vertex_count} vertices"),
            ));
        }
        if lines[v] != 0 {
            return Err(HandModelError::parse(
                path,
                line,
                format!(
                    "second weight row for vertex {v} (first at line {})",
                    lines[v]
                ),
            ));
        }
        let pairs = &tokens[1..];
        if pairs.len() % 2 != 0 {
            return Err(HandModelError::parse(
                path,
                line,
                format!(
                    "joint {} has no weight (expected `vertex_id name w name w ...`)",
                    clip(pairs[pairs.len() - 1])
                ),
            ));
        }
        let mut row = Vec::with_capacity(pairs.len() / 2);
        for pair in pairs.chunks_exact(2) {
            let name = pair[0];
            let Some(&j) = joint_ids.get(name) else {
                return Err(HandModelError::parse(
                    path,
                    line,
                    format!("unknown joint {:?} (not in {SKELETON_FILE})", clip(name)),
                ));
            };
            if row.iter().any(|&(other, _)| other == j) {
                return Err(HandModelError::parse(
                    path,
                    line,
                    format!("joint {name} appears twice in the row of vertex {v}"),
                ));
            }
            let w = parse_finite(path, line, pair[1], &|| format!("weight for {name}"))?;
            row.push((j, w));
        }
        rows[v] = row;
        lines[v] = line;
        Ok(())
    })?;
    let missing: Vec<usize> = (0..vertex_count).filter(|&v| lines[v] == 0).collect();
    if let Some(&first) = missing.first() {
        return Err(HandModelError::invalid(
            path,
            None,
            format!(
                "no weight row for {} of the {vertex_count} vertices of hand.obj (first: vertex {first})",
                missing.len()
            ),
        ));
    }
    Ok(WeightData { rows, lines })
}

pub(super) fn format_skinning_weights(model: &HandModelFiles) -> String {
    let mut s = String::from("# vertex_id joint_name weight joint_name weight ...\n");
    for (v, row) in model.skinning_weights.iter().enumerate() {
        s.push_str(&v.to_string());
        s.push(' ');
        for &(j, w) in row {
            s.push_str(&format!("{} {} ", model.joint_names[j], format_f64(w)));
        }
        s.push('\n');
    }
    s
}
