//! Line charts as PNG files with plotters' bitmap backend, text in an
//! embedded font (no system fonts), encoded with `image`.

use std::ops::Range;
use std::path::Path;
use std::sync::OnceLock;

use ab_glyph::FontRef;
use anyhow::{Context, Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::text::TextBackend;

/// The font family the charts ask for; [`font`] registers it.
const FONT: &str = "sans-serif";

/// The embedded font (Ubuntu Light, from egui's default fonts), parsed
/// once and registered with plotters, which lays text out with it;
/// [`TextBackend`] draws it.
fn font() -> Result<&'static FontRef<'static>> {
    static FONT_REF: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    FONT_REF
        .get_or_init(|| {
            let bytes = epaint_default_fonts::UBUNTU_LIGHT;
            plotters::style::register_font(FONT, FontStyle::Normal, bytes).ok()?;
            FontRef::try_from_slice(bytes).ok()
        })
        .as_ref()
        .ok_or_else(|| {
            anyhow!("the embedded plot font (Ubuntu Light) does not load: a broken build of gucr; rebuild it")
        })
}

/// One curve: its legend text, colour and points.
pub struct Series {
    /// The legend text.
    pub label: String,
    /// The line colour.
    pub colour: RGBColor,
    /// `(x, y)` in data units (for a log axis, before the logarithm).
    pub points: Vec<(f64, f64)>,
    /// Draw a dot at every point (sparse series: a log of a few epochs).
    pub dots: bool,
}

/// How the y axis maps values.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum YScale {
    /// Linear.
    Linear,
    /// Base-10 logarithmic (values at or below the range's floor are drawn
    /// on it).
    Log,
}

/// A chart's text and ranges.
pub struct Chart {
    /// Title above the chart.
    pub title: String,
    /// The x axis caption.
    pub x_desc: String,
    /// The y axis caption.
    pub y_desc: String,
    /// The x range.
    pub x: Range<f64>,
    /// The y range, in data units (positive for [`YScale::Log`]).
    pub y: Range<f64>,
    /// The y mapping.
    pub y_scale: YScale,
    /// Where the legend goes.
    pub legend: SeriesLabelPosition,
    /// Shown when there is no series (why the chart is empty).
    pub empty_note: Option<String>,
}

/// A y range for a log axis covering `values` (whole decades, at least
/// one; values at or below zero are left out; `fallback` when none is
/// positive).
pub fn log_range(values: impl Iterator<Item = f64>, fallback: Range<f64>) -> Range<f64> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite() && *v > 0.0) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return fallback;
    }
    let lo = lo.log10().floor().max(-4.0);
    let hi = hi.log10().ceil().max(lo + 1.0);
    10f64.powf(lo)..10f64.powf(hi)
}

/// A linear range from 0 to a little above the largest of `values` (1 when
/// there is none above 0).
pub fn zero_to_max(values: impl Iterator<Item = f64>) -> Range<f64> {
    let hi = values.filter(|v| v.is_finite()).fold(0.0, f64::max);
    0.0..if hi > 0.0 { hi * 1.05 } else { 1.0 }
}

/// Writes one chart as a PNG of `size` pixels.
pub fn write_chart(path: &Path, size: (u32, u32), chart: &Chart, series: &[Series]) -> Result<()> {
    write_panels(path, size, &[(chart, series)])
}

/// Writes charts side by side as one PNG of `size` pixels.
pub fn write_panels(path: &Path, size: (u32, u32), panels: &[(&Chart, &[Series])]) -> Result<()> {
    let font = font()?;
    let (w, h) = size;
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    {
        let backend = TextBackend::new(BitMapBackend::with_buffer(&mut rgb, size), font);
        let root = backend.into_drawing_area();
        let drawn = root
            .fill(&WHITE)
            .map_err(|e| anyhow!("{e}"))
            .and_then(|()| {
                let areas = root.split_evenly((1, panels.len().max(1)));
                for (area, (chart, series)) in areas.iter().zip(panels) {
                    draw(area, chart, series, h).map_err(|e| anyhow!("{e}"))?;
                }
                root.present().map_err(|e| anyhow!("{e}"))
            });
        drawn.with_context(|| format!("cannot draw {}", path.display()))?;
    }
    let mut png = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut png),
        &rgb,
        w,
        h,
        image::ExtendedColorType::Rgb8,
    )
    .with_context(|| format!("cannot encode {} as PNG", path.display()))?;
    gucr_core::results::write_atomic(path, &png)?;
    Ok(())
}

/// The label of a log axis tick at `10^v`: a decade exactly, any other
/// value to two significant digits.
fn decade_label(v: f64) -> String {
    let value = 10f64.powf(v);
    let digits = if (v - v.round()).abs() < 1e-9 {
        -v.round()
    } else {
        1.0 - v.floor()
    };
    format!("{value:.*}", digits.max(0.0) as usize)
}

/// The label of a linear axis tick: at most 3 decimals, no trailing zeros.
fn tick_label(v: f64) -> String {
    let text = format!("{v:.3}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    if text == "-0" {
        "0".into()
    } else {
        text.into()
    }
}

/// Draws one chart into `area` (text sized from the image height `h`).
fn draw<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    chart: &Chart,
    series: &[Series],
    h: u32,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let text = f64::from(h.max(200)) / 40.0;
    let title = (FONT, text * 1.4).into_font();
    let label = (FONT, text).into_font();
    let log = chart.y_scale == YScale::Log;
    let to_y = |v: f64| {
        if log { v.max(chart.y.start).log10() } else { v }
    };
    let y = to_y(chart.y.start)..to_y(chart.y.end);
    let mut c = ChartBuilder::on(area)
        .caption(&chart.title, title)
        .margin((text * 1.2) as u32)
        .x_label_area_size((text * 3.2) as u32)
        .y_label_area_size((text * 4.5) as u32)
        .build_cartesian_2d(chart.x.clone(), y.clone())?;
    let decades = (y.end - y.start).round().max(1.0) as usize + 1;
    let mut mesh = c.configure_mesh();
    mesh.x_desc(chart.x_desc.as_str())
        .y_desc(chart.y_desc.as_str())
        .label_style(label.clone())
        .axis_desc_style(label.clone())
        .light_line_style(RGBColor(235, 235, 235));
    mesh.x_label_formatter(&|v| tick_label(*v));
    if log {
        mesh.y_labels(decades)
            .y_label_formatter(&|v| decade_label(*v));
    } else {
        mesh.y_label_formatter(&|v| tick_label(*v));
    }
    mesh.draw()?;
    for s in series {
        let colour = s.colour;
        let style = colour.stroke_width(2);
        let points: Vec<(f64, f64)> = s.points.iter().map(|&(x, v)| (x, to_y(v))).collect();
        c.draw_series(LineSeries::new(points.iter().copied(), style))?
            .label(s.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        if s.dots {
            c.draw_series(points.iter().map(|&p| Circle::new(p, 3, colour.filled())))?;
        }
    }
    if series.is_empty() {
        if let Some(note) = &chart.empty_note {
            let at = (chart.x.start, f64::midpoint(y.start, y.end));
            c.draw_series(std::iter::once(Text::new(note.clone(), at, label.clone())))?;
        }
    } else {
        c.configure_series_labels()
            .position(chart.legend.clone())
            .label_font(label)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_ranges_cover_whole_decades() {
        let r = log_range([0.02, 3.0, f64::INFINITY, 0.0].into_iter(), 1.0..10.0);
        assert!((r.start - 0.01).abs() < 1e-15 && (r.end - 10.0).abs() < 1e-12);
        let r = log_range([5.0].into_iter(), 1.0..10.0);
        assert!((r.start - 1.0).abs() < 1e-12 && (r.end - 10.0).abs() < 1e-12);
        assert_eq!(log_range(std::iter::empty(), 1.0..10.0), 1.0..10.0);
        assert_eq!(decade_label(-2.0), "0.01");
        assert_eq!(decade_label(2.0), "100");
        assert_eq!(decade_label(0.5), "3.2");
        assert_eq!(decade_label(-1.5), "0.032");
        assert_eq!(tick_label(2.0), "2");
        assert_eq!(tick_label(0.1 + 0.2), "0.3");
        assert_eq!(tick_label(-0.0001), "0");
        assert_eq!(tick_label(12.5), "12.5");
        assert_eq!(zero_to_max([2.0, f64::NAN].into_iter()), 0.0..2.1);
    }
}
