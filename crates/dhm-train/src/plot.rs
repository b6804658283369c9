//! Loss-curve pictures without a plotting crate: axes with numeric ticks,
//! linear or log-10 y, one colour per series, a legend and a title, drawn
//! into an RGB image with a built-in 5x7 bitmap font ([`draw_text`], also
//! used by [`crate::mesh_view`]) and saved as PNG atomically.

use std::path::{Path, PathBuf};

use dhm_raster::draw::{GLYPH_ADVANCE, GLYPH_HEIGHT, draw_text, fill_rect, put, text_size};
use image::{Rgb, RgbImage};
use serde::{Deserialize, Serialize};

/// One named curve: `(x, y)` points in drawing order (x e.g. the iteration).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Series {
    /// Legend name.
    pub name: String,
    /// Points; non-finite ones (and non-positive y on a log axis) are
    /// skipped and break the line.
    pub points: Vec<(f64, f64)>,
}

/// How the y axis maps values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum AxisScale {
    /// Linear.
    Linear,
    /// Base-10 logarithm (losses); only positive values are drawn.
    #[default]
    Log10,
}

/// Picture settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlotConfig {
    /// Image width (pixels, at least 160); default 800.
    pub width: u32,
    /// Image height (pixels, at least 120); default 500.
    pub height: u32,
    /// y mapping; default [`AxisScale::Log10`].
    pub y_scale: AxisScale,
    /// x axis label; default `"iteration"`.
    pub x_label: String,
    /// y axis label (drawn above the axis); default `"loss"`.
    pub y_label: String,
    /// Integer magnification of the 5x7 font (1..=8); the title uses one
    /// more. Default 1.
    pub text_scale: u32,
    /// Line thickness (pixels, 1..=16); default 2.
    pub line_width: u32,
}

impl Default for PlotConfig {
    fn default() -> Self {
        Self {
            width: 800,
            height: 500,
            y_scale: AxisScale::Log10,
            x_label: "iteration".into(),
            y_label: "loss".into(),
            text_scale: 1,
            line_width: 2,
        }
    }
}

/// Why a picture cannot be drawn from the given data and settings.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PlotInputError {
    /// No series has a single drawable point.
    #[error(
        "nothing to plot: none of the {series} series has a finite point{}",
        if *log_y { " with positive y (log axis)" } else { "" }
    )]
    NoPoints {
        /// Number of series given.
        series: usize,
        /// Whether the y axis is logarithmic.
        log_y: bool,
    },
    /// A setting is out of range.
    #[error("plot config: {field} = {value}: {why}")]
    InvalidConfig {
        /// Field name.
        field: &'static str,
        /// Its value.
        value: u32,
        /// The valid range.
        why: &'static str,
    },
}

/// Errors of [`plot_loss_curves`]; every one names the output file.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Bad data or settings.
    #[error("{path}: {source}")]
    Input {
        /// Output file.
        path: PathBuf,
        /// What is wrong.
        #[source]
        source: PlotInputError,
    },
    /// PNG encoding failed.
    #[error("{path}: encoding PNG: {source}")]
    Encode {
        /// Output file.
        path: PathBuf,
        /// Encoder error.
        #[source]
        source: dhm_raster::RasterError,
    },
    /// Writing the file failed.
    #[error("{path}: writing: {source}")]
    Write {
        /// Output file.
        path: PathBuf,
        /// I/O error.
        #[source]
        source: std::io::Error,
    },
}

/// Series colours, in order (cycled past ten series).
pub const SERIES_COLORS: [[u8; 3]; 10] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
];

/// Colour of series number `index`.
pub fn series_color(index: usize) -> [u8; 3] {
    SERIES_COLORS[index % SERIES_COLORS.len()]
}

// ---------------------------------------------------------------------------
// Axes.

/// Tick positions and labels of one axis, in data units.
#[derive(Clone, Debug, PartialEq)]
struct Ticks {
    /// Axis range in mapped units (log10 of the value on a log axis).
    lo: f64,
    hi: f64,
    /// `(mapped position, label)`.
    ticks: Vec<(f64, String)>,
}

/// 1, 2 or 5 times a power of ten, at least `raw`.
fn nice_step(raw: f64) -> f64 {
    let p = 10f64.powf(raw.log10().floor());
    let m = raw / p;
    let n = if m <= 1.0 + 1e-9 {
        1.0
    } else if m <= 2.0 + 1e-9 {
        2.0
    } else if m <= 5.0 + 1e-9 {
        5.0
    } else {
        10.0
    };
    n * p
}

/// Formats a tick value that is a multiple of `step`.
fn format_tick(value: f64, step: f64) -> String {
    if value.abs() < step * 1e-6 {
        return "0".into();
    }
    let step_exp = (step.log10() + 1e-9).floor() as i32;
    let value_exp = value.abs().log10().floor() as i32;
    if value_exp >= 6 || value_exp <= -5 {
        // Mantissa digits enough to tell neighbouring ticks apart.
        let digits = (value_exp - step_exp).max(0) as usize;
        let s = format!("{value:.digits$e}");
        return s;
    }
    let decimals = (-step_exp).max(0) as usize;
    format!("{value:.decimals$}")
}

fn linear_ticks(min: f64, max: f64, max_ticks: usize) -> Ticks {
    let (min, max) = if max > min {
        (min, max)
    } else {
        // A flat curve: a unit-sized window around it.
        let pad = 0.5 * min.abs().max(1.0);
        (min - pad, max + pad)
    };
    let step = nice_step((max - min) / max_ticks.max(1) as f64);
    let lo = (min / step).floor() * step;
    let hi = (max / step).ceil() * step;
    let n = ((hi - lo) / step).round() as i64;
    let ticks = (0..=n)
        .map(|k| {
            let v = lo + k as f64 * step;
            (v, format_tick(v, step))
        })
        .collect();
    Ticks { lo, hi, ticks }
}

/// Label of `m * 10^k`.
fn format_power(m: u32, k: i32) -> String {
    if (-3..=4).contains(&k) {
        let v = m as f64 * 10f64.powi(k);
        let decimals = (-k).max(0) as usize;
        format!("{v:.decimals$}")
    } else {
        format!("{m}e{k}")
    }
}

fn log_ticks(min: f64, max: f64, max_ticks: usize) -> Ticks {
    // Snap logarithms within rounding error of a whole decade onto it, so
    // that 0.1 or 10 never add a decade.
    let snap = |l: f64| {
        if (l - l.round()).abs() < 1e-9 {
            l.round()
        } else {
            l
        }
    };
    let lo = snap(min.log10()).floor();
    let mut hi = snap(max.log10()).ceil();
    if hi <= lo {
        hi = lo + 1.0;
    }
    let decades = (hi - lo) as i64;
    let every = ((decades as usize).div_ceil(max_ticks.max(1))).max(1) as i64;
    let mut ticks = Vec::new();
    for d in 0..=decades {
        let k = (lo as i64 + d) as i32;
        if d % every == 0 {
            ticks.push((k as f64, format_power(1, k)));
        }
        if decades <= 2 && d < decades {
            for m in [2u32, 5] {
                ticks.push((k as f64 + (m as f64).log10(), format_power(m, k)));
            }
        }
    }
    Ticks { lo, hi, ticks }
}

/// Where the data lands in the image.
#[derive(Clone, Debug)]
struct Layout {
    /// Plot area, inclusive pixel bounds.
    x0: i64,
    x1: i64,
    y0: i64,
    y1: i64,
    x_ticks: Ticks,
    y_ticks: Ticks,
    log_y: bool,
}

impl Layout {
    fn map_y(&self, y: f64) -> Option<f64> {
        if !y.is_finite() || (self.log_y && y <= 0.0) {
            return None;
        }
        Some(if self.log_y { y.log10() } else { y })
    }

    /// Pixel position of data point `(x, y)`; `None` if it is not drawable.
    fn to_pixel(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        if !x.is_finite() {
            return None;
        }
        let my = self.map_y(y)?;
        let fx = (x - self.x_ticks.lo) / (self.x_ticks.hi - self.x_ticks.lo);
        let fy = (my - self.y_ticks.lo) / (self.y_ticks.hi - self.y_ticks.lo);
        Some((
            self.x0 as f64 + fx * (self.x1 - self.x0) as f64,
            self.y1 as f64 - fy * (self.y1 - self.y0) as f64,
        ))
    }
}

const TICK_LEN: i64 = 4;
const PAD: i64 = 8;

fn validate(config: &PlotConfig) -> Result<(), PlotInputError> {
    let bad = |field, value, why| Err(PlotInputError::InvalidConfig { field, value, why });
    if config.width < 160 {
        return bad("width", config.width, "must be at least 160 pixels");
    }
    if config.height < 120 {
        return bad("height", config.height, "must be at least 120 pixels");
    }
    if !(1..=8).contains(&config.text_scale) {
        return bad("text_scale", config.text_scale, "must be in 1..=8");
    }
    if !(1..=16).contains(&config.line_width) {
        return bad("line_width", config.line_width, "must be in 1..=16");
    }
    Ok(())
}

fn layout(title: &str, series: &[Series], config: &PlotConfig) -> Result<Layout, PlotInputError> {
    let log_y = config.y_scale == AxisScale::Log10;
    let (mut xmin, mut xmax) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut ymin, mut ymax) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in series {
        for &(x, y) in &s.points {
            if x.is_finite() && y.is_finite() && (!log_y || y > 0.0) {
                xmin = xmin.min(x);
                xmax = xmax.max(x);
                ymin = ymin.min(y);
                ymax = ymax.max(y);
            }
        }
    }
    if xmin > xmax {
        return Err(PlotInputError::NoPoints {
            series: series.len(),
            log_y,
        });
    }
    let s = config.text_scale as i64;
    let glyph_h = GLYPH_HEIGHT as i64 * s;
    let title_h = if title.is_empty() {
        0
    } else {
        GLYPH_HEIGHT as i64 * (s + 1) + PAD
    };
    // y label above the axis (clear of the top tick label), then the plot area.
    let y0 = PAD + title_h + glyph_h + PAD + glyph_h / 2;
    // Tick labels and the x label below.
    let y1 = config.height as i64 - 1 - (TICK_LEN + 2 + glyph_h + PAD + glyph_h + PAD);
    let plot_h = (y1 - y0).max(1);
    let max_y_ticks = ((plot_h / (3 * glyph_h)) as usize).clamp(2, 10);
    let y_ticks = if log_y {
        log_ticks(ymin, ymax, max_y_ticks)
    } else {
        linear_ticks(ymin, ymax, max_y_ticks)
    };
    let label_w = y_ticks
        .ticks
        .iter()
        .map(|(_, l)| text_size(l, config.text_scale).0 as i64)
        .max()
        .unwrap_or(0);
    let x0 = PAD + label_w + 2 + TICK_LEN;
    let x1 = config.width as i64 - 1 - 2 * PAD;
    let plot_w = (x1 - x0).max(1);
    // Room for labels of about 8 characters between x ticks.
    let max_x_ticks = ((plot_w / (10 * GLYPH_ADVANCE as i64 * s)) as usize).clamp(2, 10);
    let x_ticks = linear_ticks(xmin, xmax, max_x_ticks);
    // The last x label is centred on the right end: keep it inside the image.
    let last_w = x_ticks
        .ticks
        .last()
        .map_or(0, |(_, l)| text_size(l, config.text_scale).0 as i64);
    let x1 = x1
        .min(config.width as i64 - 1 - PAD - last_w / 2)
        .max(x0 + 1);
    Ok(Layout {
        x0,
        x1,
        y0,
        y1,
        x_ticks,
        y_ticks,
        log_y,
    })
}

/// Thick Bresenham segment, clipped to the plot area.
fn draw_segment(
    img: &mut RgbImage,
    l: &Layout,
    a: (f64, f64),
    b: (f64, f64),
    width: u32,
    color: [u8; 3],
) {
    let (mut x, mut y) = (a.0.round() as i64, a.1.round() as i64);
    let (xe, ye) = (b.0.round() as i64, b.1.round() as i64);
    let dx = (xe - x).abs();
    let dy = -(ye - y).abs();
    let sx = if x < xe { 1 } else { -1 };
    let sy = if y < ye { 1 } else { -1 };
    let mut err = dx + dy;
    let w = width as i64;
    let half = (w - 1) / 2;
    loop {
        for yy in y - half..y - half + w {
            for xx in x - half..x - half + w {
                if xx >= l.x0 && xx <= l.x1 && yy >= l.y0 && yy <= l.y1 {
                    put(img, xx, yy, color);
                }
            }
        }
        if x == xe && y == ye {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

const BLACK: [u8; 3] = [0, 0, 0];
const GRID: [u8; 3] = [232, 232, 232];
const WHITE: [u8; 3] = [255, 255, 255];

fn render(
    title: &str,
    series: &[Series],
    config: &PlotConfig,
) -> Result<(RgbImage, Layout), PlotInputError> {
    validate(config)?;
    let l = layout(title, series, config)?;
    let s = config.text_scale;
    let glyph_h = (GLYPH_HEIGHT * s) as i64;
    let mut img = RgbImage::from_pixel(config.width, config.height, Rgb(WHITE));
    let span_y = l.y_ticks.hi - l.y_ticks.lo;
    let span_x = l.x_ticks.hi - l.x_ticks.lo;
    // 1. Grid and ticks.
    for (v, label) in &l.y_ticks.ticks {
        let py = (l.y1 as f64 - (v - l.y_ticks.lo) / span_y * (l.y1 - l.y0) as f64).round() as i64;
        fill_rect(&mut img, l.x0 + 1, py, l.x1 - l.x0, 1, GRID);
        fill_rect(&mut img, l.x0 - TICK_LEN, py, TICK_LEN, 1, BLACK);
        let (tw, _) = text_size(label, s);
        draw_text(
            &mut img,
            l.x0 - TICK_LEN - 2 - tw as i64,
            py - glyph_h / 2,
            label,
            s,
            BLACK,
        );
    }
    for (v, label) in &l.x_ticks.ticks {
        let px = (l.x0 as f64 + (v - l.x_ticks.lo) / span_x * (l.x1 - l.x0) as f64).round() as i64;
        fill_rect(&mut img, px, l.y0, 1, l.y1 - l.y0, GRID);
        fill_rect(&mut img, px, l.y1 + 1, 1, TICK_LEN, BLACK);
        let (tw, _) = text_size(label, s);
        draw_text(
            &mut img,
            px - tw as i64 / 2,
            l.y1 + TICK_LEN + 2,
            label,
            s,
            BLACK,
        );
    }
    // 2. Axes.
    fill_rect(&mut img, l.x0, l.y0, 1, l.y1 - l.y0 + 1, BLACK);
    fill_rect(&mut img, l.x0, l.y1, l.x1 - l.x0 + 1, 1, BLACK);
    // 3. Curves, broken at undrawable points.
    for (k, ser) in series.iter().enumerate() {
        let color = series_color(k);
        let mut prev: Option<(f64, f64)> = None;
        for &(x, y) in &ser.points {
            let p = l.to_pixel(x, y);
            match (prev, p) {
                (Some(a), Some(b)) => draw_segment(&mut img, &l, a, b, config.line_width, color),
                (None, Some(b)) => draw_segment(&mut img, &l, b, b, config.line_width, color),
                _ => {}
            }
            prev = p;
        }
    }
    // 4. Title, axis labels, legend.
    if !title.is_empty() {
        let (tw, _) = text_size(title, s + 1);
        draw_text(
            &mut img,
            (config.width as i64 - tw as i64) / 2,
            PAD,
            title,
            s + 1,
            BLACK,
        );
    }
    draw_text(
        &mut img,
        l.x0,
        l.y0 - glyph_h / 2 - PAD - glyph_h,
        &config.y_label,
        s,
        BLACK,
    );
    let (xw, _) = text_size(&config.x_label, s);
    draw_text(
        &mut img,
        (l.x0 + l.x1) / 2 - xw as i64 / 2,
        l.y1 + TICK_LEN + 2 + glyph_h + PAD,
        &config.x_label,
        s,
        BLACK,
    );
    if !series.is_empty() {
        let swatch = 18 * s as i64;
        let row_h = glyph_h + 4;
        let name_w = series
            .iter()
            .map(|x| text_size(&x.name, s).0 as i64)
            .max()
            .unwrap_or(0);
        let box_w = 6 + swatch + 6 + name_w + 6;
        let box_h = 6 + row_h * series.len() as i64 + 2;
        let bx = l.x1 - box_w - 4;
        let by = l.y0 + 4;
        fill_rect(&mut img, bx, by, box_w, box_h, WHITE);
        for (x, y, w, h) in [
            (bx, by, box_w, 1),
            (bx, by + box_h - 1, box_w, 1),
            (bx, by, 1, box_h),
            (bx + box_w - 1, by, 1, box_h),
        ] {
            fill_rect(&mut img, x, y, w, h, [160, 160, 160]);
        }
        for (k, ser) in series.iter().enumerate() {
            let ry = by + 5 + k as i64 * row_h;
            let lw = config.line_width.max(2) as i64;
            fill_rect(
                &mut img,
                bx + 6,
                ry + glyph_h / 2 - lw / 2,
                swatch,
                lw,
                series_color(k),
            );
            draw_text(&mut img, bx + 6 + swatch + 6, ry, &ser.name, s, BLACK);
        }
    }
    Ok((img, l))
}

/// Draws the loss curves into an image (see [`plot_loss_curves`]).
pub fn render_loss_curves(
    title: &str,
    series: &[Series],
    config: &PlotConfig,
) -> Result<RgbImage, PlotInputError> {
    render(title, series, config).map(|(img, _)| img)
}

/// Draws loss curves and saves them as a PNG at `path` (atomically, parent
/// directories created): white background, axes with numeric ticks, one
/// colour per series ([`series_color`]), a legend of the names and `title`
/// on top. Non-finite points (and non-positive y on a log axis) are skipped.
pub fn plot_loss_curves(
    path: &Path,
    title: &str,
    series: &[Series],
    config: &PlotConfig,
) -> Result<(), PlotError> {
    let img = render_loss_curves(title, series, config).map_err(|source| PlotError::Input {
        path: path.to_path_buf(),
        source,
    })?;
    let bytes = dhm_raster::rgb_png(&img).map_err(|source| PlotError::Encode {
        path: path.to_path_buf(),
        source,
    })?;
    dhm_model::atomic::write_atomic(path, &bytes).map_err(|source| PlotError::Write {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve(name: &str, f: impl Fn(f64) -> f64) -> Series {
        Series {
            name: name.into(),
            points: (0..=100).map(|i| (i as f64 * 10.0, f(i as f64))).collect(),
        }
    }

    #[test]
    fn ticks_are_nice_and_cover_the_data() {
        let t = linear_ticks(0.3, 9.7, 5);
        assert_eq!((t.lo, t.hi), (0.0, 10.0));
        let labels: Vec<&str> = t.ticks.iter().map(|(_, l)| l.as_str()).collect();
        assert_eq!(labels, ["0", "2", "4", "6", "8", "10"]);
        let t = linear_ticks(0.012, 0.047, 4);
        assert!(t.lo <= 0.012 && t.hi >= 0.047);
        assert_eq!(t.ticks[1].1, "0.02");
        // Flat data still gets a window.
        let t = linear_ticks(3.0, 3.0, 5);
        assert!(t.lo < 3.0 && t.hi > 3.0);
        let t = log_ticks(2e-4, 3.0, 8);
        assert_eq!((t.lo, t.hi), (-4.0, 1.0));
        let labels: Vec<&str> = t.ticks.iter().map(|(_, l)| l.as_str()).collect();
        assert_eq!(labels, ["1e-4", "0.001", "0.01", "0.1", "1", "10"]);
        // A narrow log range gets 2x and 5x ticks.
        let t = log_ticks(0.15, 0.9, 8);
        let labels: Vec<&str> = t.ticks.iter().map(|(_, l)| l.as_str()).collect();
        assert_eq!(labels, ["0.1", "0.2", "0.5", "1"]);
        assert_eq!(format_tick(2_000_000.0, 1_000_000.0), "2e6");
        assert_eq!(format_tick(-0.5, 0.5), "-0.5");
    }

    #[test]
    fn png_is_written_with_the_configured_size() {
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path().to_path_buf();
        let path = dir.join("loss.png");
        let config = PlotConfig {
            width: 640,
            height: 360,
            ..PlotConfig::default()
        };
        let series = [
            curve("total", |i| 10.0 * (-i / 20.0).exp() + 0.01),
            curve("pose", |i| 1.0 / (1.0 + i)),
        ];
        plot_loss_curves(&path, "training loss", &series, &config).unwrap();
        let img = image::open(&path).unwrap();
        assert_eq!((img.width(), img.height()), (640, 360));
    }

    /// Pixels of `color` in rows `[y0, y1]` and columns `[x0, x1]`.
    fn count(img: &RgbImage, color: [u8; 3], x0: i64, x1: i64, y0: i64, y1: i64) -> usize {
        let mut n = 0;
        for y in y0.max(0)..=y1.min(img.height() as i64 - 1) {
            for x in x0.max(0)..=x1.min(img.width() as i64 - 1) {
                n += (img.get_pixel(x as u32, y as u32).0 == color) as usize;
            }
        }
        n
    }

    #[test]
    fn series_colours_appear_where_their_values_are() {
        let config = PlotConfig {
            y_scale: AxisScale::Linear,
            ..PlotConfig::default()
        };
        let series = [curve("high", |_| 7.3), curve("low", |_| 2.6)];
        let (img, l) = render("levels", &series, &config).unwrap();
        for (k, value) in [(0usize, 7.3), (1, 2.6)] {
            let color = series_color(k);
            // Left quarter of the curve, clear of the legend (top right).
            let (px, py) = l.to_pixel(100.0, value).unwrap();
            let (px, py) = (px.round() as i64, py.round() as i64);
            assert_eq!(img.get_pixel(px as u32, py as u32).0, color, "series {k}");
            // The whole curve sits on that row (line width 2): many pixels
            // within 1 px of it, none 5 px or more away in the plot's left half.
            let mid = (l.x0 + l.x1) / 2;
            assert!(count(&img, color, l.x0, mid, py - 1, py + 1) > (mid - l.x0) as usize);
            assert_eq!(count(&img, color, l.x0, mid, l.y0, py - 5), 0);
            assert_eq!(count(&img, color, l.x0, mid, py + 5, l.y1), 0);
        }
        // The high series is drawn above the low one.
        let (_, y_high) = l.to_pixel(0.0, 7.3).unwrap();
        let (_, y_low) = l.to_pixel(0.0, 2.6).unwrap();
        assert!(y_high < y_low);
        // And each colour shows in the legend box, above the high curve.
        for k in 0..2 {
            assert!(count(&img, series_color(k), mid_right(&l), l.x1, l.y0, l.y0 + 40) > 10);
        }
    }

    fn mid_right(l: &Layout) -> i64 {
        (l.x0 + 3 * l.x1) / 4
    }

    #[test]
    fn log_axis_skips_non_finite_and_non_positive_points() {
        let series = [Series {
            name: "depth".into(),
            points: vec![
                (0.0, 1.0),
                (1.0, f64::NAN),
                (2.0, 0.0),
                (3.0, -1.0),
                (4.0, 0.01),
                (f64::INFINITY, 1.0),
            ],
        }];
        let (img, l) = render("", &series, &PlotConfig::default()).unwrap();
        assert_eq!((l.y_ticks.lo, l.y_ticks.hi), (-2.0, 0.0));
        assert_eq!((l.x_ticks.lo, l.x_ticks.hi), (0.0, 4.0));
        // The two drawable points are isolated dots (the line is broken).
        let c = series_color(0);
        let (px, py) = l.to_pixel(4.0, 0.01).unwrap();
        assert_eq!(img.get_pixel(px.round() as u32, py.round() as u32).0, c);
        let (qx, _) = l.to_pixel(2.0, 0.1).unwrap();
        assert_eq!(
            count(&img, c, qx as i64 - 3, qx as i64 + 3, l.y0, l.y1 - 2),
            0
        );
    }

    #[test]
    fn nothing_to_plot_is_a_clear_error() {
        let series = [Series {
            name: "nan".into(),
            points: vec![(0.0, f64::NAN), (1.0, f64::NAN)],
        }];
        let scratch = tempfile::tempdir().unwrap();
        let path = scratch.path().join("loss.png");
        let err = plot_loss_curves(&path, "t", &series, &PlotConfig::default()).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("loss.png") && msg.contains("nothing to plot"),
            "{msg}"
        );
        assert!(matches!(
            err,
            PlotError::Input {
                source: PlotInputError::NoPoints {
                    series: 1,
                    log_y: true
                },
                ..
            }
        ));
        assert!(!path.exists());
        assert!(render_loss_curves("t", &[], &PlotConfig::default()).is_err());
        let tiny = PlotConfig {
            width: 10,
            ..PlotConfig::default()
        };
        assert!(matches!(
            render_loss_curves("t", &[curve("a", |_| 1.0)], &tiny),
            Err(PlotInputError::InvalidConfig { field: "width", .. })
        ));
    }
}
