//! The camera rig on a sphere around the hand.

#[allow(unused_imports)]
use super::*;

/// The colour cameras of a rig: a Fibonacci spiral over the elevation band,
/// every camera looking at the world origin with world +y up on screen.
pub fn camera_rig(config: &CameraRigConfig) -> Result<Vec<CameraCalibration>, SynthError> {
    let n = config.count;
    let (lo, hi) = (
        config.min_elevation_deg.to_radians().sin(),
        config.max_elevation_deg.to_radians().sin(),
    );
    if !(lo < hi && hi < 1.0 && lo > -1.0) {
        return Err(config_error(
            "cameras.elevation",
            "need -90 < min < max < 90",
        ));
    }
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let y = lo + (hi - lo) * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - y * y).sqrt();
            let phi = golden * i as f64;
            let dir = [r * phi.cos(), y, r * phi.sin()];
            let campos = dir.map(|d| d * config.radius_mm);
            let intr = Intrinsics {
                fx: config.focal_px,
                fy: config.focal_px,
                cx: (config.width as f64 - 1.0) / 2.0,
                cy: (config.height as f64 - 1.0) / 2.0,
            };
            let cam = Camera::look_at(
                intr,
                campos,
                [0.0; 3],
                [0.0, 1.0, 0.0],
                config.width,
                config.height,
            )?;
            Ok(CameraCalibration {
                name: format!("{}", 400_001 + i),
                fx: intr.fx,
                fy: intr.fy,
                cx: intr.cx,
                cy: intr.cy,
                rotation: cam.rotation,
                position: cam.campos,
                width: config.width,
                height: config.height,
            })
        })
        .collect()
}

/// A dataset calibration as a renderer camera (full image, no crop).
pub fn camera_from_calibration(c: &CameraCalibration) -> Camera {
    Camera {
        intrinsics: Intrinsics {
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
        },
        rotation: c.rotation,
        campos: c.position,
        image_affine: None,
        width: c.width,
        height: c.height,
    }
}
