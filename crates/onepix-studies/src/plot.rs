//! Plots with plotters: one or more panels of curves and points with error bars, and an optional
//! strip of reconstructed images under them (PNG only: an SVG of N² pixel rectangles per image
//! would be megabytes; the SVG carries the panels).
//!
//! Text is drawn by ab_glyph from the DejaVu Sans file in `assets/` (licence beside it), so the
//! output needs no system fonts and is identical on every machine.

use crate::error::{write_file, StudyError};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // The embedded file is a valid TTF (checked by a test); a failure would only lose text.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mark {
    /// A solid line through the points.
    Line,
    /// A dashed line through the points.
    Dashed,
    /// Filled circles (with error bars where given).
    Points,
}

/// One labelled set of (x, y) values.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// The points, in data units (not transformed for log axes).
    pub points: Vec<(f64, f64)>,
    /// Half-heights of the error bars, one per point (Points only).
    pub errors: Option<Vec<f64>>,
    /// How it is drawn.
    pub mark: Mark,
    /// Index into the palette.
    pub color: usize,
}

impl Series {
    /// A series with no error bars.
    pub fn new(
        label: impl Into<String>,
        points: Vec<(f64, f64)>,
        mark: Mark,
        color: usize,
    ) -> Self {
        Self {
            label: label.into(),
            points,
            errors: None,
            mark,
            color,
        }
    }
}

/// Where a panel's legend sits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LegendAt {
    /// Bottom right corner.
    #[default]
    LowerRight,
    /// Top right corner.
    UpperRight,
    /// Right edge, halfway up.
    MiddleRight,
    /// Bottom left corner.
    LowerLeft,
}

/// One chart: axes, labels and series.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Panel {
    /// Caption above the chart.
    pub title: String,
    /// X axis label, with units.
    pub x_label: String,
    /// Y axis label, with units.
    pub y_label: String,
    /// Logarithmic x axis.
    pub x_log: bool,
    /// Logarithmic y axis.
    pub y_log: bool,
    /// Multiply x values by this for the tick labels (e.g. 1e9 to label metres in nm).
    pub x_tick_scale: f64,
    /// The data.
    pub series: Vec<Series>,
    /// Where the legend goes (chosen per figure so it hides no data).
    pub legend: LegendAt,
}

/// A reconstructed image shown in the strip under the panels.
#[derive(Debug, Clone, PartialEq)]
pub struct StripImage {
    /// Caption under the image.
    pub caption: String,
    /// Side N.
    pub size: usize,
    /// N×N values, row-major, autoscaled to gray for display.
    pub pixels: Vec<f64>,
}

/// A figure: panels side by side, an optional image strip below.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// The charts, left to right.
    pub panels: Vec<Panel>,
    /// Images under the charts (PNG only).
    pub strip: Vec<StripImage>,
    /// Width of one panel in pixels.
    pub panel_width_px: u32,
    /// Height of the chart row in pixels.
    pub height_px: u32,
}

/// Height of the image strip in pixels, when there is one.
pub const STRIP_HEIGHT_PX: u32 = 210;

impl Figure {
    /// A figure of `panels` at 800×560 px per panel, no strip.
    pub fn new(panels: Vec<Panel>) -> Self {
        Self {
            panels,
            strip: Vec::new(),
            panel_width_px: 800,
            height_px: 560,
        }
    }

    /// The PNG's size in pixels (width, height).
    pub fn png_size_px(&self) -> (u32, u32) {
        let strip = if self.strip.is_empty() {
            0
        } else {
            STRIP_HEIGHT_PX
        };
        (self.svg_size_px().0, self.height_px + strip)
    }

    /// The SVG's size in pixels (width, height).
    pub fn svg_size_px(&self) -> (u32, u32) {
        (
            self.panel_width_px * self.panels.len().max(1) as u32,
            self.height_px,
        )
    }

    /// Write `stem.png` and `stem.svg`.
    pub fn write(&self, stem: &Path) -> Result<(), StudyError> {
        register_font();
        let png_path = stem.with_extension("png");
        let svg_path = stem.with_extension("svg");
        let plot_err = |path: &Path, e: String| StudyError::Plot {
            path: path.to_owned(),
            detail: e,
        };
        let (w, h) = self.png_size_px();
        let mut rgb = vec![255u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
            self.draw(&root, true)
                .map_err(|e| plot_err(&png_path, e.to_string()))?;
            root.present()
                .map_err(|e| plot_err(&png_path, e.to_string()))?;
        }
        write_file(&png_path, &encode_png(w, h, &rgb, png::ColorType::Rgb)?)?;
        let mut svg = String::new();
        {
            let (sw, sh) = self.svg_size_px();
            let root = SVGBackend::with_string(&mut svg, (sw, sh)).into_drawing_area();
            self.draw(&root, false)
                .map_err(|e| plot_err(&svg_path, e.to_string()))?;
            root.present()
                .map_err(|e| plot_err(&svg_path, e.to_string()))?;
        }
        write_file(&svg_path, svg.as_bytes())
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        with_strip: bool,
    ) -> Result<(), Box<dyn std::error::Error + 'static>>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let (charts, strip) = root.split_vertically(self.height_px);
        let columns = charts.split_evenly((1, self.panels.len().max(1)));
        for (panel, area) in self.panels.iter().zip(columns.iter()) {
            draw_panel(panel, area)?;
        }
        if with_strip && !self.strip.is_empty() {
            draw_strip(&self.strip, &strip)?;
        }
        Ok(())
    }
}

/// Distinct colours for up to eight series, then repeating.
pub fn palette(i: usize) -> RGBColor {
    const COLORS: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    COLORS[i % COLORS.len()]
}

fn axis(v: f64, log: bool) -> Option<f64> {
    if !v.is_finite() {
        return None;
    }
    if log {
        (v > 0.0).then(|| v.log10())
    } else {
        Some(v)
    }
}

fn range_of(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() || !hi.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 * (1.0 + lo.abs()) {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

fn tick_text(v: f64, log: bool, scale: f64) -> String {
    let value = if log { 10f64.powf(v) } else { v } * scale;
    if value == 0.0 {
        return "0".to_owned();
    }
    let a = value.abs();
    if log && (1e-2..1e4).contains(&a) {
        // Ticks fall at round log10 values, i.e. odd data values: two significant digits read best.
        let digits = (1 - a.log10().floor() as i32).max(0) as usize;
        return format!("{value:.digits$}");
    }
    if (1e-2..1e4).contains(&a) {
        let text = format!("{value:.3}");
        text.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        format!("{value:.1e}")
    }
}

fn draw_panel<DB: DrawingBackend>(
    panel: &Panel,
    area: &DrawingArea<DB, Shift>,
) -> Result<(), Box<dyn std::error::Error + 'static>>
where
    DB::ErrorType: 'static,
{
    let transformed: Vec<Vec<(f64, f64, f64, f64)>> = panel
        .series
        .iter()
        .map(|s| {
            s.points
                .iter()
                .enumerate()
                .filter_map(|(i, &(x, y))| {
                    let e = s
                        .errors
                        .as_ref()
                        .and_then(|e| e.get(i).copied())
                        .unwrap_or(0.0);
                    let e = if e.is_finite() { e.abs() } else { 0.0 };
                    let tx = axis(x, panel.x_log)?;
                    let ty = axis(y, panel.y_log)?;
                    let lo = axis(y - e, panel.y_log).unwrap_or(ty);
                    let hi = axis(y + e, panel.y_log).unwrap_or(ty);
                    Some((tx, ty, lo, hi))
                })
                .collect()
        })
        .collect();
    let (x0, x1) = range_of(transformed.iter().flatten().map(|p| p.0));
    let (y0, y1) = range_of(
        transformed
            .iter()
            .flatten()
            .flat_map(|p| [p.1, p.2, p.3].into_iter()),
    );
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    let scale = if panel.x_tick_scale == 0.0 {
        1.0
    } else {
        panel.x_tick_scale
    };
    let x_fmt = |v: &f64| tick_text(*v, panel.x_log, scale);
    let y_fmt = |v: &f64| tick_text(*v, panel.y_log, 1.0);
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for (series, points) in panel.series.iter().zip(&transformed) {
        let color = palette(series.color);
        let legend_color = color;
        match series.mark {
            Mark::Line => chart
                .draw_series(LineSeries::new(
                    points.iter().map(|p| (p.0, p.1)),
                    color.stroke_width(2),
                ))?
                .label(series.label.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], legend_color.stroke_width(2))
                }),
            Mark::Dashed => chart
                .draw_series(DashedLineSeries::new(
                    points.iter().map(|p| (p.0, p.1)),
                    6,
                    4,
                    color.stroke_width(2),
                ))?
                .label(series.label.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], legend_color.stroke_width(1))
                }),
            Mark::Points => {
                chart.draw_series(points.iter().filter(|p| p.3 > p.2).map(|p| {
                    PathElement::new(vec![(p.0, p.2), (p.0, p.3)], color.stroke_width(2))
                }))?;
                chart
                    .draw_series(
                        points
                            .iter()
                            .map(|p| Circle::new((p.0, p.1), 4, color.filled())),
                    )?
                    .label(series.label.as_str())
                    .legend(move |(x, y)| Circle::new((x + 10, y), 4, legend_color.filled()))
            }
        };
    }
    if panel.series.iter().any(|s| !s.label.is_empty()) {
        chart
            .configure_series_labels()
            .position(match panel.legend {
                LegendAt::LowerRight => SeriesLabelPosition::LowerRight,
                LegendAt::UpperRight => SeriesLabelPosition::UpperRight,
                LegendAt::MiddleRight => SeriesLabelPosition::MiddleRight,
                LegendAt::LowerLeft => SeriesLabelPosition::LowerLeft,
            })
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
    }
    Ok(())
}

fn draw_strip<DB: DrawingBackend>(
    images: &[StripImage],
    area: &DrawingArea<DB, Shift>,
) -> Result<(), Box<dyn std::error::Error + 'static>>
where
    DB::ErrorType: 'static,
{
    let cells = area.split_evenly((1, images.len()));
    for (image, cell) in images.iter().zip(cells.iter()) {
        let (cw, _) = cell.dim_in_pixel();
        let side = 160u32.min(cw.saturating_sub(8)).max(1);
        let x_off = (cw.saturating_sub(side) / 2) as i32;
        let gray = crate::image::autoscale_8bit(&image.pixels);
        let n = image.size.max(1);
        for py in 0..side {
            for px in 0..side {
                let sx = (px as usize * n) / side as usize;
                let sy = (py as usize * n) / side as usize;
                let g = gray.get(sy * n + sx).copied().unwrap_or(0);
                cell.draw_pixel((x_off + px as i32, 6 + py as i32), &RGBColor(g, g, g))?;
            }
        }
        cell.draw(&Text::new(
            image.caption.clone(),
            (x_off, 6 + side as i32 + 6),
            ("sans-serif", 14),
        ))?;
    }
    Ok(())
}

/// Encode 8-bit pixels as PNG.
pub fn encode_png(
    width: u32,
    height: u32,
    data: &[u8],
    color: png::ColorType,
) -> Result<Vec<u8>, StudyError> {
    let mut out = Vec::new();
    let fail = |e: png::EncodingError| StudyError::Plot {
        path: "png".into(),
        detail: e.to_string(),
    };
    {
        let mut encoder = png::Encoder::new(&mut out, width, height);
        encoder.set_color(color);
        encoder.set_depth(png::BitDepth::Eight);
        // Plots are mostly flat colour: the best compression makes them several times smaller.
        encoder.set_compression(png::Compression::Best);
        encoder.set_filter(png::FilterType::Paeth);
        encoder.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
        let mut writer = encoder.write_header().map_err(fail)?;
        writer.write_image_data(data).map_err(fail)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figure_writes_png_and_svg_of_the_stated_size() {
        let dir = tempfile::tempdir().unwrap();
        let mut figure = Figure::new(vec![Panel {
            title: "test".into(),
            x_label: "power (W)".into(),
            y_label: "SNR (dB)".into(),
            x_log: true,
            series: vec![
                Series::new("line", vec![(1e-9, 1.0), (1e-6, 30.0)], Mark::Line, 0),
                Series {
                    errors: Some(vec![1.0, 2.0]),
                    ..Series::new("points", vec![(1e-9, 2.0), (1e-6, 29.0)], Mark::Points, 1)
                },
            ],
            ..Panel::default()
        }]);
        figure.strip.push(StripImage {
            caption: "1 µW".into(),
            size: 4,
            pixels: (0..16).map(f64::from).collect(),
        });
        figure.write(&dir.path().join("fig")).unwrap();
        let png = std::fs::read(dir.path().join("fig.png")).unwrap();
        let decoder = png::Decoder::new(std::io::Cursor::new(png));
        let reader = decoder.read_info().unwrap();
        let info = reader.info();
        assert_eq!((info.width, info.height), (800, 560 + STRIP_HEIGHT_PX));
        let svg = std::fs::read_to_string(dir.path().join("fig.svg")).unwrap();
        assert!(svg.starts_with("<svg"));
        assert!(svg.contains("width=\"800\"") && svg.contains("height=\"560\""));
        assert!(svg.contains("SNR (dB)"));
    }

    #[test]
    fn tick_labels_read_in_data_units() {
        assert_eq!(tick_text(-6.0, true, 1.0), "1.0e-6");
        assert_eq!(tick_text(520e-9, false, 1e9), "520");
        assert_eq!(tick_text(0.0, false, 1.0), "0");
        assert_eq!(tick_text(1.2, true, 1.0), "16");
        assert_eq!(tick_text(-0.6, true, 1.0), "0.25");
    }
}
