//! Camera calibration files in the reference `KRT` format.
//!
//! A file is a list of blocks: a camera name line, three lines of the 3x3
//! intrinsic matrix `K`, one line of distortion coefficients (ignored: the
//! reference uses none), three lines of the 3x4 extrinsic matrix `[R|t]`
//! (`p_cam = R p_world + t`, millimetres) and a blank line. The camera centre
//! is `campos = -R^T t`. Only colour cameras (names starting with `40`) are
//! kept.

use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{DataError, parse_f64, read_text, write_bytes};

/// Prefix of the colour cameras' names in the reference studio.
pub const COLOUR_CAMERA_PREFIX: &str = "40";

/// One pinhole camera (no distortion).
///
/// `p_cam = rotation (p_world - position)`, `u = fx x/z + cx`,
/// `v = fy y/z + cy`; world and camera units are millimetres, `u, v` are
/// continuous image coordinates of a `width x height` image in which pixel
/// `(i, j)` (column, row) has its centre at the integer point `(i, j)` (the
/// OpenCV convention the reference crops with; see [`crate::crop`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraCalibration {
    /// Camera name as written in the file (e.g. `400002`).
    pub name: String,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// `camera_from_world` rotation, row-major.
    pub rotation: [[f64; 3]; 3],
    /// Camera centre `campos` in world space, mm.
    pub position: [f64; 3],
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl CameraCalibration {
    /// World point (mm) to camera space (mm): `R (p - campos)`.
    pub fn world_to_camera(&self, p_world: [f64; 3]) -> [f64; 3] {
        let d = [
            p_world[0] - self.position[0],
            p_world[1] - self.position[1],
            p_world[2] - self.position[2],
        ];
        let r = &self.rotation;
        [
            r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2],
            r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2],
            r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2],
        ]
    }

    /// Projects a world point (mm) to `[u, v, z]` (pixels, pixels, camera z
    /// in mm). `None` when the point is not in front of the camera (`z <= 0`).
    pub fn project(&self, p_world: [f64; 3]) -> Option<[f64; 3]> {
        let [x, y, z] = self.world_to_camera(p_world);
        if z <= 0.0 || !z.is_finite() {
            return None;
        }
        Some([self.fx * x / z + self.cx, self.fy * y / z + self.cy, z])
    }

    /// The translation `t = -R campos` of the file's `[R|t]`.
    pub fn translation(&self) -> [f64; 3] {
        let t = self.world_to_camera([0.0; 3]);
        [t[0], t[1], t[2]]
    }

    /// Whether this is a colour camera of the reference studio.
    pub fn is_colour(&self) -> bool {
        self.name.starts_with(COLOUR_CAMERA_PREFIX)
    }
}

/// How to read a `KRT` file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KrtReadConfig {
    /// Image width the intrinsics refer to (after scaling). Default 334
    /// (`KRT_512`).
    pub image_width: u32,
    /// Image height the intrinsics refer to. Default 512.
    pub image_height: u32,
    /// Factor applied to `fx, fy, cx, cy`. Default 1 for `KRT_512`; the
    /// reference code reads the 4K `KRT` with 1/8.
    pub intrinsics_scale: f64,
    /// Keep only colour cameras (names starting with `40`). Default true.
    pub colour_only: bool,
}

impl Default for KrtReadConfig {
    fn default() -> Self {
        Self {
            image_width: 334,
            image_height: 512,
            intrinsics_scale: 1.0,
            colour_only: true,
        }
    }
}

/// The cameras of a `KRT` file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraSet {
    /// Kept cameras, in file order.
    pub cameras: Vec<CameraCalibration>,
    /// How many non-colour cameras were dropped.
    pub dropped_non_colour: usize,
}

/// Tolerance on `|R^T R - I|` entries for a rotation to be accepted.
const ROTATION_TOLERANCE: f64 = 1e-3;

/// Reads a `KRT` file.
pub fn read_krt(path: &Path, config: &KrtReadConfig) -> Result<CameraSet, DataError> {
    let text = read_text(path)?;
    parse_krt(path, &text, config)
}

/// Parses the text of a `KRT` file; `path` is only used in errors.
pub fn parse_krt(path: &Path, text: &str, config: &KrtReadConfig) -> Result<CameraSet, DataError> {
    let lines: Vec<&str> = text.lines().collect();
    let mut cameras = Vec::new();
    let mut dropped = 0;
    let mut i = 0;
    let floats = |index: usize, count: usize, field: &str| -> Result<Vec<f64>, DataError> {
        let line_no = index + 1;
        let line = lines
            .get(index)
            .ok_or_else(|| DataError::parse(path, line_no, field, "unexpected end of file"))?;
        let mut tokens = line.split_whitespace();
        let mut values = Vec::with_capacity(count);
        for k in 0..count {
            values.push(parse_f64(
                path,
                line_no,
                &format!("{field}[{k}]"),
                tokens.next(),
            )?);
        }
        if tokens.next().is_some() {
            return Err(DataError::parse(
                path,
                line_no,
                field,
                format!("more than {count} values"),
            ));
        }
        Ok(values)
    };
    while i < lines.len() {
        if lines[i].trim().is_empty() {
            i += 1;
            continue;
        }
        let name = lines[i].trim().to_string();
        if name.split_whitespace().count() != 1 {
            return Err(DataError::parse(
                path,
                i + 1,
                "camera name",
                format!("`{name}` is not one word"),
            ));
        }
        let k: Vec<Vec<f64>> = (0..3)
            .map(|r| floats(i + 1 + r, 3, &format!("K row {r}")))
            .collect::<Result<_, _>>()?;
        // Distortion: any number of finite values, ignored.
        let dist_line = i + 4;
        let dist = lines.get(dist_line).ok_or_else(|| {
            DataError::parse(path, dist_line + 1, "distortion", "unexpected end of file")
        })?;
        for (n, token) in dist.split_whitespace().enumerate() {
            parse_f64(
                path,
                dist_line + 1,
                &format!("distortion[{n}]"),
                Some(token),
            )?;
        }
        let rt: Vec<Vec<f64>> = (0..3)
            .map(|r| floats(i + 5 + r, 4, &format!("[R|t] row {r}")))
            .collect::<Result<_, _>>()?;
        let end = i + 8;
        if let Some(line) = lines.get(end)
            && !line.trim().is_empty()
        {
            return Err(DataError::parse(
                path,
                end + 1,
                "separator",
                "expected a blank line after [R|t]",
            ));
        }
        let (fx, fy) = (k[0][0], k[1][1]);
        if fx <= 0.0 || fy <= 0.0 {
            return Err(DataError::parse(
                path,
                i + 2,
                "K",
                "focal lengths must be positive",
            ));
        }
        let rotation = [
            [rt[0][0], rt[0][1], rt[0][2]],
            [rt[1][0], rt[1][1], rt[1][2]],
            [rt[2][0], rt[2][1], rt[2][2]],
        ];
        for a in 0..3 {
            for b in 0..3 {
                let dot: f64 = (0..3).map(|r| rotation[r][a] * rotation[r][b]).sum();
                let expected = if a == b { 1.0 } else { 0.0 };
                if (dot - expected).abs() > ROTATION_TOLERANCE {
                    return Err(DataError::parse(
                        path,
                        i + 6,
                        "R",
                        "not a rotation (R^T R != I)",
                    ));
                }
            }
        }
        let r = &rotation;
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        if det < 0.0 {
            return Err(DataError::parse(
                path,
                i + 6,
                "R",
                format!("a reflection, not a rotation (det R = {det:.6})"),
            ));
        }
        let t = [rt[0][3], rt[1][3], rt[2][3]];
        // campos = -R^T t
        let position = [
            -(rotation[0][0] * t[0] + rotation[1][0] * t[1] + rotation[2][0] * t[2]),
            -(rotation[0][1] * t[0] + rotation[1][1] * t[1] + rotation[2][1] * t[2]),
            -(rotation[0][2] * t[0] + rotation[1][2] * t[1] + rotation[2][2] * t[2]),
        ];
        let s = config.intrinsics_scale;
        let camera = CameraCalibration {
            name,
            fx: fx * s,
            fy: fy * s,
            cx: k[0][2] * s,
            cy: k[1][2] * s,
            rotation,
            position,
            width: config.image_width,
            height: config.image_height,
        };
        if config.colour_only && !camera.is_colour() {
            dropped += 1;
        } else {
            cameras.push(camera);
        }
        i = end + 1;
    }
    if cameras.is_empty() {
        return Err(DataError::parse(
            path,
            lines.len().max(1),
            "cameras",
            if dropped > 0 {
                format!(
                    "none of its {dropped} cameras is a colour camera (a name starting with `40`)"
                )
            } else {
                "the file holds no camera".to_string()
            },
        ));
    }
    Ok(CameraSet {
        cameras,
        dropped_non_colour: dropped,
    })
}

/// Formats cameras in the `KRT` format (zero distortion, `t = -R campos`).
/// Floats are written in Rust's shortest round-trip form, so reading the
/// text back gives the same values up to the `campos -> t -> campos` round
/// trip (~1e-12 mm).
pub fn format_krt(cameras: &[CameraCalibration]) -> String {
    let mut out = String::new();
    for c in cameras {
        let t = c.translation();
        let r = &c.rotation;
        // Writing into a String cannot fail.
        let _ = writeln!(out, "{}", c.name);
        let _ = writeln!(out, "{} 0 {}", c.fx, c.cx);
        let _ = writeln!(out, "0 {} {}", c.fy, c.cy);
        let _ = writeln!(out, "0 0 1");
        let _ = writeln!(out, "0 0 0 0 0");
        for row in 0..3 {
            let _ = writeln!(out, "{} {} {} {}", r[row][0], r[row][1], r[row][2], t[row]);
        }
        let _ = writeln!(out);
    }
    out
}

/// Writes cameras to a `KRT` file (see [`format_krt`]).
pub fn write_krt(path: &Path, cameras: &[CameraCalibration]) -> Result<(), DataError> {
    write_bytes(path, format_krt(cameras).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    const SAMPLE: &str = "400002\n100 0 160\n0 120 250\n0 0 1\n0 0 0 0 0\n1 0 0 10\n0 1 0 20\n0 0 1 30\n\n\
410001\n1 0 0\n0 1 0\n0 0 1\n0 0 0 0 0\n1 0 0 0\n0 1 0 0\n0 0 1 0\n\n\
400005\n200 0 167\n0 200 256\n0 0 1\n0.1 0.2 0 0 0\n0 -1 0 0\n1 0 0 0\n0 0 1 1000\n\n";

    fn p() -> &'static Path {
        Path::new("KRT_512")
    }

    #[test]
    fn reads_blocks_drops_non_colour_and_computes_campos() {
        let set = parse_krt(p(), SAMPLE, &KrtReadConfig::default()).unwrap();
        assert_eq!(set.dropped_non_colour, 1);
        assert_eq!(set.cameras.len(), 2);
        let c = &set.cameras[0];
        assert_eq!(c.name, "400002");
        assert_eq!((c.fx, c.fy, c.cx, c.cy), (100.0, 120.0, 160.0, 250.0));
        assert_eq!((c.width, c.height), (334, 512));
        // R = I, t = (10,20,30) -> campos = -t
        assert_eq!(c.position, [-10.0, -20.0, -30.0]);
        // second kept camera: R rotates, t = (0,0,1000); campos = -R^T t = (0,0,-1000)
        let c = &set.cameras[1];
        assert_eq!(c.position, [-0.0, -0.0, -1000.0]);
    }

    #[test]
    fn reflections_empty_files_and_no_colour_camera_are_errors() {
        // The first camera's R with its first row negated: det -1.
        let reflected = SAMPLE.replacen("1 0 0 10", "-1 0 0 10", 1);
        let e = parse_krt(p(), &reflected, &KrtReadConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains(":6:") && e.contains("reflection"), "{e}");
        let e = parse_krt(p(), "", &KrtReadConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("no camera"), "{e}");
        let depth_only = "410001\n1 0 0\n0 1 0\n0 0 1\n0 0 0 0 0\n1 0 0 0\n0 1 0 0\n0 0 1 0\n\n";
        let e = parse_krt(p(), depth_only, &KrtReadConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("colour camera"), "{e}");
        // Read with every camera, it is fine.
        let all = KrtReadConfig {
            colour_only: false,
            ..KrtReadConfig::default()
        };
        assert_eq!(parse_krt(p(), depth_only, &all).unwrap().cameras.len(), 1);
    }

    #[test]
    fn projection_hand_computed() {
        let set = parse_krt(p(), SAMPLE, &KrtReadConfig::default()).unwrap();
        let c = &set.cameras[0];
        // p_world (0,0,70): p_cam = (10,20,100); u = 100*0.1+160 = 170, v = 120*0.2+250 = 274
        let [u, v, z] = c.project([0.0, 0.0, 70.0]).unwrap();
        assert!(
            (u - 170.0).abs() < 1e-12 && (v - 274.0).abs() < 1e-12 && (z - 100.0).abs() < 1e-12
        );
        // behind the camera
        assert!(c.project([0.0, 0.0, -40.0]).is_none());
        // camera 2: R maps world x to cam -y... p_world (10,0,0) -> d = (10,0,1000) -> cam (0,10,1000)
        let c = &set.cameras[1];
        let [u, v, z] = c.project([10.0, 0.0, 0.0]).unwrap();
        assert!((u - 167.0).abs() < 1e-12, "u {u}");
        assert!((v - (200.0 * 0.01 + 256.0)).abs() < 1e-12, "v {v}");
        assert!((z - 1000.0).abs() < 1e-12);
    }

    #[test]
    fn intrinsics_scale_and_size_are_parameters() {
        let config = KrtReadConfig {
            image_width: 2668,
            image_height: 4096,
            intrinsics_scale: 0.125,
            colour_only: false,
        };
        let set = parse_krt(p(), SAMPLE, &config).unwrap();
        assert_eq!(set.cameras.len(), 3);
        assert_eq!(set.dropped_non_colour, 0);
        assert_eq!(set.cameras[0].fx, 12.5);
        assert_eq!(set.cameras[0].width, 2668);
    }

    #[test]
    fn writer_round_trips() {
        let set = parse_krt(p(), SAMPLE, &KrtReadConfig::default()).unwrap();
        let a = 0.3_f64;
        let mut cams = set.cameras.clone();
        cams.push(CameraCalibration {
            name: "400123".into(),
            fx: 512.25,
            fy: 511.75,
            cx: 166.9,
            cy: 255.1,
            rotation: [
                [a.cos(), 0.0, a.sin()],
                [0.0, 1.0, 0.0],
                [-a.sin(), 0.0, a.cos()],
            ],
            position: [123.456, -789.0, 1500.5],
            width: 334,
            height: 512,
        });
        let text = format_krt(&cams);
        let back = parse_krt(p(), &text, &KrtReadConfig::default()).unwrap();
        assert_eq!(back.cameras.len(), cams.len());
        for (x, y) in cams.iter().zip(&back.cameras) {
            assert_eq!(x.name, y.name);
            assert_eq!((x.fx, x.fy, x.cx, x.cy), (y.fx, y.fy, y.cx, y.cy));
            assert_eq!(x.rotation, y.rotation);
            for k in 0..3 {
                // tolerance 1e-9 mm: campos -> t -> campos in f64
                assert!((x.position[k] - y.position[k]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let bad = SAMPLE.replacen("0 120 250", "0 abc 250", 1);
        let e = parse_krt(p(), &bad, &KrtReadConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("KRT_512:3:") && e.contains("K row 1[1]"), "{e}");
        let nan = SAMPLE.replacen("1 0 0 10", "1 0 0 NaN", 1);
        let e = parse_krt(p(), &nan, &KrtReadConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains(":6:") && e.contains("not finite"), "{e}");
        let truncated = &SAMPLE[..SAMPLE.find("0 0 1 30").unwrap()];
        let e = parse_krt(p(), truncated, &KrtReadConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains(":8:") && e.contains("end of file"), "{e}");
        let not_rot = SAMPLE.replacen("1 0 0 10", "2 0 0 10", 1);
        let e = parse_krt(p(), &not_rot, &KrtReadConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a rotation"), "{e}");
        let e = read_krt(Path::new("/nonexistent/KRT_512"), &KrtReadConfig::default()).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/KRT_512"));
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut rng = crate::test_rng::Rng::new(7);
        for _ in 0..300 {
            let text = rng.text(200, b"0123456789.- \n\tae40x");
            let _ = parse_krt(p(), &text, &KrtReadConfig::default());
        }
    }
}
