//! `skeleton.txt`: joint names and parents.

#[allow(unused_imports)]
use super::*;

pub(super) struct SkeletonData {
    pub(super) names: Vec<String>,
    pub(super) parents: Vec<Option<usize>>,
    pub(super) lines: Vec<usize>,
}

pub(super) fn parse_skeleton(path: &Path, bytes: &[u8]) -> Result<SkeletonData, HandModelError> {
    struct Entry {
        name: String,
        id: usize,
        parent: Option<usize>,
        line: usize,
    }
    let mut entries: Vec<Entry> = Vec::new();
    let mut line_of_name: HashMap<String, usize> = HashMap::new();
    let mut line_of_id: HashMap<usize, usize> = HashMap::new();
    for_each_data_line(path, bytes, |line, tokens| {
        let [name, id, parent] = tokens else {
            return Err(HandModelError::parse(
                path,
                line,
                format!(
                    "expected `joint_name joint_id parent_id`, found {} fields",
                    tokens.len()
                ),
            ));
        };
        let id: usize = id.parse().map_err(|_| {
            HandModelError::parse(
                path,
                line,
                format!(
                    "joint id `{}` of {} is not a non-negative integer",
                    clip(id),
                    clip(name)
                ),
            )
        })?;
        let parent_value: i64 = parent.parse().map_err(|_| {
            HandModelError::parse(
                path,
                line,
                format!(
                    "parent id `{}` of {} is not an integer",
                    clip(parent),
                    clip(name)
                ),
            )
        })?;
        let parent = match parent_value {
            -1 => None,
            p if p >= 0 => Some(p as usize),
            p => {
                return Err(HandModelError::parse(
                    path,
                    line,
                    format!("parent id {p} of {name}: use -1 for the root"),
                ));
            }
        };
        if let Some(first) = line_of_name.get(*name) {
            return Err(HandModelError::parse(
                path,
                line,
                format!("duplicate joint {name} (first defined at line {first})"),
            ));
        }
        if let Some(first) = line_of_id.get(&id) {
            return Err(HandModelError::parse(
                path,
                line,
                format!("duplicate joint id {id} for {name} (first used at line {first})"),
            ));
        }
        line_of_name.insert(name.to_string(), line);
        line_of_id.insert(id, line);
        entries.push(Entry {
            name: name.to_string(),
            id,
            parent,
            line,
        });
        Ok(())
    })?;
    if entries.len() != JOINT_COUNT {
        let missing: Vec<String> = (0..JOINT_COUNT)
            .map(reference_name)
            .filter(|n| !line_of_name.contains_key(n))
            .collect();
        let mut message = format!("expected {JOINT_COUNT} joints, found {}", entries.len());
        if !missing.is_empty() {
            message.push_str(&format!("; missing {}", missing.join(", ")));
        }
        return Err(HandModelError::invalid(path, None, message));
    }
    if let Some(e) = entries.iter().find(|e| e.id >= JOINT_COUNT) {
        return Err(HandModelError::parse(
            path,
            e.line,
            format!(
                "joint id {} of {} is out of range 0..={}",
                e.id,
                e.name,
                JOINT_COUNT - 1
            ),
        ));
    }
    // 22 distinct ids in 0..22: a permutation.
    entries.sort_by_key(|e| e.id);
    Ok(SkeletonData {
        names: entries.iter().map(|e| e.name.clone()).collect(),
        parents: entries.iter().map(|e| e.parent).collect(),
        lines: entries.iter().map(|e| e.line).collect(),
    })
}

pub(super) fn format_skeleton(model: &HandModelFiles) -> String {
    let mut s = String::from("# joint_name joint_id parent_id (-1 = root)\n");
    for (j, name) in model.joint_names.iter().enumerate() {
        let parent = model.parents[j].map_or(-1, |p| p as i64);
        s.push_str(&format!("{name} {j} {parent}\n"));
    }
    s
}
