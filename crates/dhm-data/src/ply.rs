//! PLY meshes: the reference reconstruction scans
//! (`3D_scans_decimated/subject_N/%06d.ply`) and our own mesh exports.
//!
//! Reader: `ascii`, `binary_little_endian` (and `binary_big_endian`);
//! `element vertex` with numeric `x y z` (other properties such as normals
//! or colours skipped, honouring their sizes); `element face` with a list
//! property `vertex_indices` (or `vertex_index`), polygons fan-triangulated
//! (`a b c d` -> `a b c`, `a c d`); any other element skipped. Non-finite
//! coordinates and out-of-range indices are errors.
//!
//! Writer: `float x y z` and `list uchar int vertex_indices`, the layout
//! MeshLab and Blender write and read.

use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{DataError, read_bytes, write_bytes};

/// An indexed triangle mesh (mm).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TriangleMesh {
    /// Vertex positions.
    pub positions: Vec<[f64; 3]>,
    /// Triangles as 0-based vertex indices.
    pub triangles: Vec<[u32; 3]>,
}

/// PLY body encoding.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum PlyFormat {
    /// Text.
    Ascii,
    /// Little-endian binary (compact; the default).
    #[default]
    BinaryLittleEndian,
    /// Big-endian binary (read only in practice; written for completeness).
    BinaryBigEndian,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ScalarType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl ScalarType {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Self::F32 | Self::F64)
    }

    fn decode(self, b: &[u8], big_endian: bool) -> f64 {
        let mut a = [0u8; 8];
        let n = self.size();
        a[..n].copy_from_slice(&b[..n]);
        if big_endian {
            a[..n].reverse();
        }
        match self {
            Self::I8 => a[0] as i8 as f64,
            Self::U8 => a[0] as f64,
            Self::I16 => i16::from_le_bytes([a[0], a[1]]) as f64,
            Self::U16 => u16::from_le_bytes([a[0], a[1]]) as f64,
            Self::I32 => i32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Self::U32 => u32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Self::F32 => f32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Self::F64 => f64::from_le_bytes(a),
        }
    }
}

#[derive(Clone, Debug)]
enum Property {
    Scalar {
        name: String,
        ty: ScalarType,
    },
    List {
        name: String,
        count: ScalarType,
        item: ScalarType,
    },
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

struct Header {
    format: PlyFormat,
    elements: Vec<Element>,
    /// Byte offset of the body.
    body: usize,
    /// Number of header lines (the body's first line is `lines + 1`).
    lines: usize,
}

fn parse_header(path: &Path, bytes: &[u8]) -> Result<Header, DataError> {
    let mut pos = 0;
    let mut line_no = 0;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let rest = &bytes[pos..];
        let end = rest.iter().position(|&b| b == b'\n').ok_or_else(|| {
            DataError::parse(
                path,
                line_no + 1,
                "header",
                "unexpected end of file before `end_header`",
            )
        })?;
        line_no += 1;
        pos += end + 1;
        let line = std::str::from_utf8(&rest[..end])
            .map_err(|_| DataError::parse(path, line_no, "header", "not ASCII"))?
            .trim_end_matches('\r');
        let tokens: Vec<&str> = line.split_whitespace().collect();
        if line_no == 1 {
            if line.trim() != "ply" {
                return Err(DataError::parse(
                    path,
                    1,
                    "magic",
                    "the file does not start with `ply`",
                ));
            }
            continue;
        }
        let err = |field: &str, message: &str| DataError::parse(path, line_no, field, message);
        match tokens.first().copied() {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => {
                format = Some(match tokens.get(1).copied() {
                    Some("ascii") => PlyFormat::Ascii,
                    Some("binary_little_endian") => PlyFormat::BinaryLittleEndian,
                    Some("binary_big_endian") => PlyFormat::BinaryBigEndian,
                    _ => {
                        return Err(err(
                            "format",
                            "expected ascii, binary_little_endian or binary_big_endian",
                        ));
                    }
                });
            }
            Some("element") => {
                let (Some(name), Some(count), None) = (tokens.get(1), tokens.get(2), tokens.get(3))
                else {
                    return Err(err("element", "expected `element <name> <count>`"));
                };
                let count = count
                    .parse()
                    .map_err(|_| err("element count", "not a non-negative integer"))?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    properties: Vec::new(),
                });
            }
            Some("property") => {
                let element = elements
                    .last_mut()
                    .ok_or_else(|| err("property", "property before any element"))?;
                let ty = |name: Option<&&str>| {
                    name.and_then(|n| ScalarType::parse(n))
                        .ok_or_else(|| err("property type", "unknown type"))
                };
                let property = if tokens.get(1) == Some(&"list") {
                    let (count, item) = (ty(tokens.get(2))?, ty(tokens.get(3))?);
                    if !count.is_integer() {
                        return Err(err("property list", "list count type must be an integer"));
                    }
                    match (tokens.get(4), tokens.get(5)) {
                        (Some(name), None) => Property::List {
                            name: name.to_string(),
                            count,
                            item,
                        },
                        _ => {
                            return Err(err(
                                "property",
                                "expected `property list <count> <item> <name>`",
                            ));
                        }
                    }
                } else {
                    match (tokens.get(2), tokens.get(3)) {
                        (Some(name), None) => Property::Scalar {
                            name: name.to_string(),
                            ty: ty(tokens.get(1))?,
                        },
                        _ => return Err(err("property", "expected `property <type> <name>`")),
                    }
                };
                element.properties.push(property);
            }
            Some("end_header") => break,
            Some(other) => return Err(err("header", &format!("unknown keyword `{other}`"))),
        }
    }
    let format = format.ok_or_else(|| {
        DataError::parse(path, line_no, "format", "no `format` line in the header")
    })?;
    Ok(Header {
        format,
        elements,
        body: pos,
        lines: line_no,
    })
}

/// Where one vertex/face value lives, for the body readers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Role {
    Ignore,
    Coordinate(usize),
    FaceIndices,
}

fn roles(element: &Element) -> Vec<Role> {
    element
        .properties
        .iter()
        .map(|p| match (element.name.as_str(), p) {
            ("vertex", Property::Scalar { name, .. }) => match name.as_str() {
                "x" => Role::Coordinate(0),
                "y" => Role::Coordinate(1),
                "z" => Role::Coordinate(2),
                _ => Role::Ignore,
            },
            ("face", Property::List { name, .. })
                if name == "vertex_indices" || name == "vertex_index" =>
            {
                Role::FaceIndices
            }
            _ => Role::Ignore,
        })
        .collect()
}

/// Mesh being assembled; polygons fan-triangulated.
struct Builder<'a> {
    path: &'a Path,
    mesh: TriangleMesh,
}

impl Builder<'_> {
    fn polygon(
        &mut self,
        indices: &[f64],
        where_: &dyn Fn(&str) -> DataError,
    ) -> Result<(), DataError> {
        if indices.len() < 3 {
            return Err(where_(&format!(
                "a face has {} vertices (< 3)",
                indices.len()
            )));
        }
        let mut ids = Vec::with_capacity(indices.len());
        for &i in indices {
            if i < 0.0 || i > u32::MAX as f64 || i.fract() != 0.0 {
                return Err(where_(&format!("vertex index {i} is not a valid index")));
            }
            ids.push(i as u32);
        }
        for k in 1..ids.len() - 1 {
            self.mesh.triangles.push([ids[0], ids[k], ids[k + 1]]);
        }
        Ok(())
    }

    fn finish(self) -> Result<TriangleMesh, DataError> {
        let n = self.mesh.positions.len();
        if let Some((f, t)) = self
            .mesh
            .triangles
            .iter()
            .enumerate()
            .find(|(_, t)| t.iter().any(|&i| i as usize >= n))
        {
            return Err(DataError::invalid(
                self.path,
                "vertex_indices",
                format!("triangle {f} {t:?} indexes past the {n} vertices"),
            ));
        }
        Ok(self.mesh)
    }
}

fn check_vertex_element(path: &Path, header: &Header) -> Result<(), DataError> {
    match header.elements.iter().find(|e| e.name == "vertex") {
        Some(e) => {
            let r = roles(e);
            for (axis, name) in ["x", "y", "z"].iter().enumerate() {
                if !r.contains(&Role::Coordinate(axis)) {
                    return Err(DataError::parse(
                        path,
                        header.lines,
                        "vertex",
                        format!("no `{name}` property"),
                    ));
                }
            }
            Ok(())
        }
        None => Err(DataError::parse(
            path,
            header.lines,
            "vertex",
            "no `element vertex`",
        )),
    }
}

fn read_ascii_body(path: &Path, bytes: &[u8], header: &Header) -> Result<TriangleMesh, DataError> {
    let text = std::str::from_utf8(&bytes[header.body..])
        .map_err(|_| DataError::parse(path, header.lines + 1, "body", "not ASCII"))?;
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (header.lines + 1 + i, l))
        .filter(|(_, l)| !l.trim().is_empty());
    let end_line = header.lines + text.lines().count() + 1;
    let mut b = Builder {
        path,
        mesh: TriangleMesh::default(),
    };
    for element in &header.elements {
        let roles = roles(element);
        for _ in 0..element.count {
            let (line_no, line) = lines.next().ok_or_else(|| {
                DataError::parse(
                    path,
                    end_line,
                    &element.name,
                    format!(
                        "unexpected end of file: expected {} `{}` lines",
                        element.count, element.name
                    ),
                )
            })?;
            let mut tokens = line.split_whitespace();
            let mut value = |field: &str, ty: ScalarType| -> Result<f64, DataError> {
                let t = tokens
                    .next()
                    .ok_or_else(|| DataError::parse(path, line_no, field, "missing value"))?;
                let v: f64 = t.parse().map_err(|_| {
                    DataError::parse(path, line_no, field, format!("`{t}` is not a number"))
                })?;
                if !v.is_finite() {
                    return Err(DataError::parse(
                        path,
                        line_no,
                        field,
                        format!("`{t}` is not finite"),
                    ));
                }
                if ty.is_integer() && v.fract() != 0.0 {
                    return Err(DataError::parse(
                        path,
                        line_no,
                        field,
                        format!("`{t}` is not an integer"),
                    ));
                }
                Ok(v)
            };
            let mut xyz = [0.0; 3];
            for (p, role) in element.properties.iter().zip(&roles) {
                match p {
                    Property::Scalar { name, ty } => {
                        let v = value(name, *ty)?;
                        if let Role::Coordinate(axis) = role {
                            xyz[*axis] = v;
                        }
                    }
                    Property::List { name, count, item } => {
                        let n = value(name, *count)?;
                        if !(0.0..=1e6).contains(&n) {
                            return Err(DataError::parse(path, line_no, name, "bad list length"));
                        }
                        let items: Vec<f64> = (0..n as usize)
                            .map(|_| value(name, *item))
                            .collect::<Result<_, _>>()?;
                        if *role == Role::FaceIndices {
                            b.polygon(&items, &|m| DataError::parse(path, line_no, name, m))?;
                        }
                    }
                }
            }
            if tokens.next().is_some() {
                return Err(DataError::parse(
                    path,
                    line_no,
                    &element.name,
                    "more values than properties",
                ));
            }
            if element.name == "vertex" {
                b.mesh.positions.push(xyz);
            }
        }
    }
    b.finish()
}

fn read_binary_body(
    path: &Path,
    bytes: &[u8],
    header: &Header,
    big_endian: bool,
) -> Result<TriangleMesh, DataError> {
    let mut pos = header.body;
    let mut b = Builder {
        path,
        mesh: TriangleMesh::default(),
    };
    let take = |pos: &mut usize, ty: ScalarType, what: &str| -> Result<f64, DataError> {
        let n = ty.size();
        if *pos + n > bytes.len() {
            return Err(DataError::binary(
                path,
                *pos,
                format!("truncated in `{what}`"),
            ));
        }
        let v = ty.decode(&bytes[*pos..*pos + n], big_endian);
        *pos += n;
        Ok(v)
    };
    for element in &header.elements {
        let roles = roles(element);
        if element.properties.is_empty() {
            continue;
        }
        // Each instance takes at least one byte: reject absurd counts before looping.
        if element.count > bytes.len() - pos {
            return Err(DataError::binary(
                path,
                pos,
                format!(
                    "truncated: {} `{}` elements cannot fit",
                    element.count, element.name
                ),
            ));
        }
        for _ in 0..element.count {
            let mut xyz = [0.0; 3];
            for (p, role) in element.properties.iter().zip(&roles) {
                let start = pos;
                match p {
                    Property::Scalar { name, ty } => {
                        let v = take(&mut pos, *ty, name)?;
                        if let Role::Coordinate(axis) = role {
                            if !v.is_finite() {
                                return Err(DataError::binary(
                                    path,
                                    start,
                                    format!("vertex `{name}` is {v}"),
                                ));
                            }
                            xyz[*axis] = v;
                        }
                    }
                    Property::List { name, count, item } => {
                        let n = take(&mut pos, *count, name)?;
                        if n < 0.0 || n as usize * item.size() > bytes.len() - pos {
                            return Err(DataError::binary(
                                path,
                                start,
                                format!("bad list length {n} in `{name}`"),
                            ));
                        }
                        if *role == Role::FaceIndices {
                            let items: Vec<f64> = (0..n as usize)
                                .map(|_| take(&mut pos, *item, name))
                                .collect::<Result<_, _>>()?;
                            b.polygon(&items, &|m| {
                                DataError::binary(path, start, format!("`{name}`: {m}"))
                            })?;
                        } else {
                            pos += n as usize * item.size();
                        }
                    }
                }
            }
            if element.name == "vertex" {
                b.mesh.positions.push(xyz);
            }
        }
    }
    b.finish()
}

/// Parses PLY bytes; `path` is only used in errors.
pub fn parse_ply(path: &Path, bytes: &[u8]) -> Result<TriangleMesh, DataError> {
    let header = parse_header(path, bytes)?;
    check_vertex_element(path, &header)?;
    match header.format {
        PlyFormat::Ascii => read_ascii_body(path, bytes, &header),
        PlyFormat::BinaryLittleEndian => read_binary_body(path, bytes, &header, false),
        PlyFormat::BinaryBigEndian => read_binary_body(path, bytes, &header, true),
    }
}

/// Reads a PLY mesh.
pub fn read_ply(path: &Path) -> Result<TriangleMesh, DataError> {
    parse_ply(path, &read_bytes(path)?)
}

/// Encodes a mesh as PLY: `float x y z` (positions rounded to f32), `uchar
/// red green blue` when per-vertex colours are given, and `list uchar int
/// vertex_indices`.
///
/// # Panics
/// If `colors` is given and not one per vertex.
pub fn format_ply(mesh: &TriangleMesh, colors: Option<&[[u8; 3]]>, format: PlyFormat) -> Vec<u8> {
    if let Some(c) = colors {
        assert_eq!(
            c.len(),
            mesh.positions.len(),
            "format_ply: {} colours for {} vertices",
            c.len(),
            mesh.positions.len()
        );
    }
    let name = match format {
        PlyFormat::Ascii => "ascii",
        PlyFormat::BinaryLittleEndian => "binary_little_endian",
        PlyFormat::BinaryBigEndian => "binary_big_endian",
    };
    let mut header = String::new();
    let _ = write!(
        header,
        "ply\nformat {name} 1.0\ncomment dhm-data\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
        mesh.positions.len(),
    );
    if colors.is_some() {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    let _ = write!(
        header,
        "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.triangles.len()
    );
    let mut out = header.into_bytes();
    match format {
        PlyFormat::Ascii => {
            let mut body = String::new();
            for (k, p) in mesh.positions.iter().enumerate() {
                let _ = write!(body, "{} {} {}", p[0] as f32, p[1] as f32, p[2] as f32);
                if let Some(c) = colors {
                    let _ = write!(body, " {} {} {}", c[k][0], c[k][1], c[k][2]);
                }
                body.push('\n');
            }
            for t in &mesh.triangles {
                let _ = writeln!(body, "3 {} {} {}", t[0], t[1], t[2]);
            }
            out.extend(body.as_bytes());
        }
        PlyFormat::BinaryLittleEndian | PlyFormat::BinaryBigEndian => {
            let big = format == PlyFormat::BinaryBigEndian;
            for (k, p) in mesh.positions.iter().enumerate() {
                for &c in p {
                    let c = c as f32;
                    out.extend(if big {
                        c.to_be_bytes()
                    } else {
                        c.to_le_bytes()
                    });
                }
                if let Some(c) = colors {
                    out.extend(c[k]);
                }
            }
            for t in &mesh.triangles {
                out.push(3);
                for &i in t {
                    let i = i as i32;
                    out.extend(if big {
                        i.to_be_bytes()
                    } else {
                        i.to_le_bytes()
                    });
                }
            }
        }
    }
    out
}

/// Writes a mesh as PLY (see [`format_ply`]).
pub fn write_ply(path: &Path, mesh: &TriangleMesh, format: PlyFormat) -> Result<(), DataError> {
    write_bytes(path, &format_ply(mesh, None, format))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("000123.ply")
    }

    const ASCII: &str = "ply\r\nformat ascii 1.0\ncomment made by hand\nelement vertex 4\nproperty float x\n\
property float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\n\
property uchar red\nproperty list uchar float junk\nelement face 2\nproperty list uint8 uint32 vertex_indices\n\
property uchar flag\nelement edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n\
0 0 0 0 0 1 255 2 9 9\n1 0 0 0 0 1 255 0\n1 1 0 0 0 1 255 1 7\n0 1 2.5 0 0 1 255 0\n\
4 0 1 2 3 1\n3 3 2 1 0\n0 1\n";

    fn expected() -> TriangleMesh {
        TriangleMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 2.5],
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3], [3, 2, 1]],
        }
    }

    #[test]
    fn ascii_golden_with_extra_properties_quads_and_elements() {
        assert_eq!(parse_ply(p(), ASCII.as_bytes()).unwrap(), expected());
    }

    #[test]
    fn binary_golden_with_doubles_and_normals() {
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty double x\nproperty double y\n\
property double z\nproperty short s\nproperty list uchar int junk\nelement material 2\n\
property float shininess\nproperty list uchar uchar tag\nelement face 1\nproperty uchar pre\n\
property list uchar int vertex_indices\nend_header\n"
            .to_vec();
        for (i, v) in [[1.5, -2.0, 3.25], [0.0, 0.0, 1.0], [7.0, 8.0, 9.0]]
            .iter()
            .enumerate()
        {
            for c in v {
                b.extend(f64::to_le_bytes(*c));
            }
            b.extend(5i16.to_le_bytes());
            b.push(i as u8); // junk list of i ints
            for _ in 0..i {
                b.extend(99i32.to_le_bytes());
            }
        }
        for m in 0..2u8 {
            b.extend(0.5f32.to_le_bytes());
            b.push(m + 1); // tag list of m + 1 bytes
            b.extend(std::iter::repeat_n(7u8, m as usize + 1));
        }
        b.push(42);
        b.push(3);
        for i in [2i32, 0, 1] {
            b.extend(i.to_le_bytes());
        }
        let m = parse_ply(p(), &b).unwrap();
        assert_eq!(
            m.positions,
            vec![[1.5, -2.0, 3.25], [0.0, 0.0, 1.0], [7.0, 8.0, 9.0]]
        );
        assert_eq!(m.triangles, vec![[2, 0, 1]]);
        // truncation anywhere in the body is an error naming a byte offset
        for n in 0..b.len() {
            assert!(parse_ply(p(), &b[..n]).is_err(), "prefix {n} accepted");
        }
    }

    #[test]
    fn writer_round_trips_and_ascii_is_golden() {
        let mesh = expected();
        for format in [
            PlyFormat::Ascii,
            PlyFormat::BinaryLittleEndian,
            PlyFormat::BinaryBigEndian,
        ] {
            assert_eq!(
                parse_ply(p(), &format_ply(&mesh, None, format)).unwrap(),
                mesh,
                "{format:?}"
            );
            // Per-vertex colours are extra properties the reader skips.
            let colors: Vec<[u8; 3]> = (0..mesh.positions.len() as u8)
                .map(|k| [k, 200, 255 - k])
                .collect();
            let colored = format_ply(&mesh, Some(&colors), format);
            assert!(String::from_utf8_lossy(&colored).contains("property uchar red\n"));
            assert_eq!(
                parse_ply(p(), &colored).unwrap(),
                mesh,
                "{format:?} with colours"
            );
        }
        let text = String::from_utf8(format_ply(&mesh, None, PlyFormat::Ascii)).unwrap();
        assert!(
            text.ends_with("end_header\n0 0 0\n1 0 0\n1 1 0\n0 1 2.5\n3 0 1 2\n3 0 2 3\n3 3 2 1\n"),
            "{text}"
        );
        let bin = format_ply(&mesh, None, PlyFormat::BinaryLittleEndian);
        let header_len = bin.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        assert_eq!(bin.len() - header_len, 4 * 12 + 3 * 13);
    }

    #[test]
    fn errors_name_file_line_field() {
        let e = parse_ply(
            p(),
            ASCII.replace("1 1 0 0 0 1", "1 nan 0 0 0 1").as_bytes(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("000123.ply:22:") && e.contains("`y`"), "{e}");
        let e = parse_ply(p(), ASCII.replace("3 3 2 1 0", "3 3 2 9 0").as_bytes())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("vertex_indices") && e.contains("past the 4"),
            "{e}"
        );
        let e = parse_ply(p(), ASCII.replace("property float y\n", "").as_bytes())
            .unwrap_err()
            .to_string();
        assert!(e.contains("no `y`"), "{e}");
        let e = parse_ply(p(), ASCII.strip_suffix("0 1\n").unwrap().as_bytes())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("000123.ply:26:") && e.contains("`edge`") && e.contains("end of file"),
            "{e}"
        );

        let e = parse_ply(p(), b"obj\n").unwrap_err().to_string();
        assert!(e.contains("000123.ply:1:") && e.contains("magic"), "{e}");
        let mut nan = format_ply(&expected(), None, PlyFormat::BinaryLittleEndian);
        let at = nan.len() - 3 * 13 - 4;
        nan[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        let e = parse_ply(p(), &nan).unwrap_err().to_string();
        assert!(e.contains("byte") && e.contains("NaN"), "{e}");
    }

    #[test]
    fn random_and_mutated_bytes_never_panic() {
        let mut rng = crate::test_rng::Rng::new(5);
        let good = format_ply(&expected(), None, PlyFormat::BinaryLittleEndian);
        for _ in 0..2000 {
            let mut b = good.clone();
            for _ in 0..1 + rng.below(3) {
                let i = rng.below(b.len());
                b[i] = rng.below(256) as u8;
            }
            let _ = parse_ply(p(), &b);
            let mut a = ASCII.as_bytes().to_vec();
            let i = rng.below(a.len());
            a[i] = b"0123456789 \n-.x"[rng.below(15)];
            let _ = parse_ply(p(), &a);
        }
    }
}
