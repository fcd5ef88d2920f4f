//! PNG figures for the ground station: time series, error norms and x-y trajectories.
//!
//! This module owns turning plain numbers (a [`Figure`]) into a PNG file with
//! [`render_png`]. It knows nothing about robots or formations: callers hand it
//! labelled series, labelled dashed vertical lines (events such as a formation
//! switch) and labelled markers (such as robot positions at that switch).
//!
//! Text is drawn with DejaVu Sans embedded in the binary (bytes from the
//! `dejavu` crate, registered with plotters' `ab_glyph` backend), because the
//! machines this runs on, CI included, have no system fonts and plotters' own
//! font lookup would find nothing there.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{register_font, FontStyle};

/// Smallest accepted image side in pixels: below this the axes, tick labels
/// and title leave no room for the plot itself.
const MIN_SIDE: u32 = 120;
/// Largest accepted image side in pixels: the bitmap is held in memory at
/// 3 bytes per pixel, so this caps it at roughly 800 MB.
const MAX_SIDE: u32 = 16_384;
/// Values beyond this magnitude are treated like non-finite ones, so that
/// padding a range and taking its span can never overflow to infinity (an
/// infinite axis range would make the tick computation meaningless).
const MAX_MAGNITUDE: f64 = 1e300;
/// Font family name the embedded font is registered under. It is the name
/// plotters uses for its default text styles (legend, tick labels), so every
/// piece of text picks up the embedded font without being told.
const FONT_FAMILY: &str = "sans-serif";

/// Line colours, one per series in order. These are the "tab10" colours: distinct
/// from each other and readable on white. The series after the first ten take them
/// again half-way to white (as "tab20" pairs them), so that up to twenty lines differ;
/// see [`series_colour`].
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// The colour of the `i`-th series: [`PALETTE`] for the first ten, then its colours half-way
/// to white for the next ten, and so on alternating.
fn series_colour(i: usize) -> RGBColor {
    let RGBColor(r, g, b) = PALETTE[i % PALETTE.len()];
    if (i / PALETTE.len()).is_multiple_of(2) {
        return RGBColor(r, g, b);
    }
    let light = |c: u8| c + (255 - c) / 2;
    RGBColor(light(r), light(g), light(b))
}

/// One line of the figure: points joined in the order given.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Series {
    /// Legend text; an empty label leaves the series out of the legend.
    pub label: String,
    /// `(x, y)` points. Non-finite points (and non-positive `y` on a log axis)
    /// are skipped and break the line there rather than being bridged.
    pub points: Vec<(f64, f64)>,
}

/// A labelled point, e.g. a robot's position at the formation switch.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Marker {
    /// Text drawn beside the circle.
    pub label: String,
    /// Position in data coordinates.
    pub x: f64,
    /// Position in data coordinates.
    pub y: f64,
}

/// Everything needed to draw one chart.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Figure {
    /// Title above the chart; empty for none.
    pub title: String,
    /// Description under the x axis.
    pub x_label: String,
    /// Description beside the y axis.
    pub y_label: String,
    /// Lines, each in its own colour and named in the legend.
    pub series: Vec<Series>,
    /// Dashed vertical lines at `x` with a label, e.g. `(15.0, "formation switch")`.
    pub vertical_lines: Vec<(f64, String)>,
    /// Labelled circles.
    pub markers: Vec<Marker>,
    /// Log-scale y axis (for error norms spanning decades); non-positive
    /// values are skipped.
    pub log_y: bool,
    /// Same scale on both axes (for x-y trajectories): the axis ranges are
    /// padded so one metre is the same length on both. Ignored with `log_y`,
    /// where a shared scale has no meaning.
    pub equal_aspect: bool,
}

impl Series {
    /// The curve `label` through `points`; with `floor`, drawn no lower than it (errors touch
    /// zero where curves cross, and on a log axis those dips would dwarf the rest).
    pub fn new(
        label: impl Into<String>,
        points: impl IntoIterator<Item = (f64, f64)>,
        floor: Option<f64>,
    ) -> Self {
        Series {
            label: label.into(),
            points: points
                .into_iter()
                .map(|(x, y)| (x, floor.map_or(y, |f| y.max(f))))
                .collect(),
        }
    }
}

impl Figure {
    /// Errors over time on a log axis, the formation switch at `switch` marked.
    pub fn errors_over_time(
        title: impl Into<String>,
        y: &str,
        series: Vec<Series>,
        switch: f64,
    ) -> Self {
        Figure {
            title: title.into(),
            x_label: "time [s]".to_string(),
            y_label: y.to_string(),
            series,
            vertical_lines: vec![(switch, "formation switch".to_string())],
            log_y: true,
            ..Figure::default()
        }
    }

    /// Paths on the plane in metres, one metre as long on both axes.
    pub fn paths(title: impl Into<String>, series: Vec<Series>, markers: Vec<Marker>) -> Self {
        Figure {
            title: title.into(),
            x_label: "x [m]".to_string(),
            y_label: "y [m]".to_string(),
            series,
            markers,
            equal_aspect: true,
            ..Figure::default()
        }
    }
}

/// Why a figure could not be rendered.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The requested image is too small to hold axes and labels, or so large
    /// that its in-memory bitmap would be unreasonable.
    #[error("image size {width}x{height} px is not supported: each side must be {min}..={max} px", min = MIN_SIDE, max = MAX_SIDE)]
    InvalidSize {
        /// Requested width in pixels.
        width: u32,
        /// Requested height in pixels.
        height: u32,
    },
    /// The output path does not end in `.png`. The encoder chooses the file
    /// format from the extension, so anything else would not give a PNG.
    #[error("output path {0} must end in .png")]
    NotPng(PathBuf),
    /// The embedded font could not be parsed; only a broken build of the
    /// font crate would cause this.
    #[error("the embedded DejaVu Sans font could not be loaded")]
    Font,
    /// Drawing or writing the image failed, e.g. the directory does not exist
    /// or is not writable.
    #[error("drawing {path} failed: {message}")]
    Draw {
        /// The file that was being written.
        path: PathBuf,
        /// What the drawing backend reported.
        message: String,
    },
}

/// Renders `figure` as a `width` x `height` PNG at `path` (which must end in
/// `.png`), replacing any file there.
///
/// Empty figures, empty series and series with only non-finite points render
/// as an empty chart rather than failing. Long series are thinned for drawing
/// to at most four points per pixel column (first, lowest, highest, last), so
/// tens of thousands of points draw quickly and no spike disappears.
pub fn render_png(path: &Path, figure: &Figure, width: u32, height: u32) -> Result<(), PlotError> {
    let side_ok = |s: u32| (MIN_SIDE..=MAX_SIDE).contains(&s);
    if !side_ok(width) || !side_ok(height) {
        return Err(PlotError::InvalidSize { width, height });
    }
    let is_png = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !is_png {
        return Err(PlotError::NotPng(path.to_path_buf()));
    }
    ensure_font()?;

    let draw_err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let layout = Layout::new(width, height);
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(&e))?;
    let area = if figure.title.is_empty() {
        root.clone()
    } else {
        // Drawn by hand rather than with `titled`: that leaves at most 5 px
        // above the text, and the ab_glyph backend draws capitals slightly
        // above their anchor, so the title's top would be clipped.
        let band = (layout.title_px * 1.6).round() as u32 + layout.margin;
        let (top, rest) = root.split_vertically(band);
        let style = TextStyle::from((FONT_FAMILY, layout.title_px, FontStyle::Bold).into_font())
            .pos(Pos::new(HPos::Center, VPos::Center));
        let centre = ((width / 2) as i32, (band / 2 + layout.margin / 2) as i32);
        top.draw_text(&figure.title, &style, centre)
            .map_err(|e| draw_err(&e))?;
        rest
    };

    let log_y = figure.log_y;
    let bounds = DataBounds::of(figure);
    let drawn = if log_y {
        let y = log_range(bounds.y);
        let x = linear_range(bounds.x);
        draw_chart(
            &area,
            figure,
            &layout,
            x,
            y.log_scale(),
            Some(&log_tick_label),
        )
    } else {
        let mut x = linear_range(bounds.x);
        let mut y = linear_range(bounds.y);
        if figure.equal_aspect {
            let (w, h) = plot_size(&area, &layout).map_err(|e| draw_err(&e))?;
            (x, y) = equalise(x, y, w, h);
        }
        draw_chart(&area, figure, &layout, x, y, None)
    };
    drawn.map_err(|e| draw_err(&e))?;
    // `present` writes the file; dropping the backend would also write it but
    // would swallow the error.
    root.present().map_err(|e| draw_err(&e))
}

/// Registers the embedded font with plotters once per process. The outcome is
/// remembered so a broken font fails every call the same way instead of
/// re-parsing it each time.
fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        register_font(FONT_FAMILY, FontStyle::Normal, dejavu::sans::regular()).is_ok()
            && register_font(FONT_FAMILY, FontStyle::Bold, dejavu::sans::bold()).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(PlotError::Font)
    }
}

/// Text sizes and reserved areas, scaled with the image so that a large
/// figure is not all plot with tiny text, nor a small one all labels.
struct Layout {
    title_px: f64,
    desc_px: f64,
    tick_px: f64,
    note_px: f64,
    margin: u32,
    margin_right: u32,
    x_label_area: u32,
    y_label_area: u32,
    line_width: u32,
    marker_radius: i32,
}

impl Layout {
    fn new(width: u32, height: u32) -> Self {
        // 500 px on the short side is the size the base numbers were tuned at.
        let s = (f64::from(width.min(height)) / 500.0).clamp(0.6, 4.0);
        let px = |v: f64| (v * s).round() as u32;
        Self {
            title_px: 24.0 * s,
            desc_px: 18.0 * s,
            tick_px: 14.0 * s,
            note_px: 14.0 * s,
            margin: px(10.0),
            // Room for the last x tick label, which is centred on the edge.
            margin_right: px(25.0),
            x_label_area: px(55.0),
            y_label_area: px(85.0),
            line_width: px(2.0).max(1),
            marker_radius: px(5.0).max(3) as i32,
        }
    }

    fn builder<'a, 'b>(
        &self,
        area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    ) -> ChartBuilder<'a, 'b, BitMapBackend<'b>> {
        let mut b = ChartBuilder::on(area);
        b.margin(self.margin)
            .margin_right(self.margin_right)
            .x_label_area_size(self.x_label_area)
            .y_label_area_size(self.y_label_area);
        b
    }
}

/// Pixel size of the plotting area the chart will get. Building a chart only
/// splits the area (nothing is drawn without a caption), so a throw-away
/// build gives the exact size, whatever plotters' layout rules are.
fn plot_size(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    layout: &Layout,
) -> Result<(u32, u32), DrawingAreaErrorKind<<BitMapBackend<'static> as DrawingBackend>::ErrorType>>
{
    let probe = layout
        .builder(area)
        .build_cartesian_2d(0f64..1f64, 0f64..1f64)?;
    Ok(probe.plotting_area().dim_in_pixel())
}

/// Smallest and largest drawable value on each axis, `None` when nothing is
/// drawable there.
struct DataBounds {
    x: Option<(f64, f64)>,
    y: Option<(f64, f64)>,
}

impl DataBounds {
    fn of(figure: &Figure) -> Self {
        let mut b = Self { x: None, y: None };
        let log_y = figure.log_y;
        let points = figure.series.iter().flat_map(|s| s.points.iter().copied());
        let markers = figure.markers.iter().map(|m| (m.x, m.y));
        for (x, y) in points.chain(markers) {
            if drawable(x, y, log_y) {
                widen(&mut b.x, x);
                widen(&mut b.y, y);
            }
        }
        // Vertical lines only need an x; leaving one off the axis would hide it.
        for &(x, _) in &figure.vertical_lines {
            if usable(x) {
                widen(&mut b.x, x);
            }
        }
        b
    }
}

fn widen(bounds: &mut Option<(f64, f64)>, v: f64) {
    *bounds = Some(match *bounds {
        None => (v, v),
        Some((lo, hi)) => (lo.min(v), hi.max(v)),
    });
}

fn usable(v: f64) -> bool {
    v.is_finite() && v.abs() <= MAX_MAGNITUDE
}

/// Whether a point can be placed on the chart at all.
fn drawable(x: f64, y: f64, log_y: bool) -> bool {
    usable(x) && usable(y) && (!log_y || y > 0.0)
}

/// Linear axis range: the data plus 5 % each side so lines do not sit on the
/// frame; a single value gets a range around it; no data gets `0..1`.
fn linear_range(bounds: Option<(f64, f64)>) -> Range<f64> {
    match bounds {
        None => 0.0..1.0,
        Some((lo, hi)) if hi - lo <= f64::EPSILON * hi.abs().max(lo.abs()) => {
            let pad = if hi == 0.0 { 1.0 } else { 0.1 * hi.abs() };
            lo - pad..hi + pad
        }
        Some((lo, hi)) => {
            let pad = 0.05 * (hi - lo);
            lo - pad..hi + pad
        }
    }
}

/// Log axis range: widened to whole decades, so there is always at least one
/// labelled decade tick; no data gets `1..10`.
fn log_range(bounds: Option<(f64, f64)>) -> Range<f64> {
    let Some((lo, hi)) = bounds else {
        return 1.0..10.0;
    };
    let lo_dec = lo.log10().floor();
    let mut hi_dec = hi.log10().ceil();
    if hi_dec <= lo_dec {
        hi_dec = lo_dec + 1.0;
    }
    10f64.powf(lo_dec)..10f64.powf(hi_dec)
}

/// Widens the shorter-scaled axis about its centre so both axes have the same
/// data units per pixel on a `w` x `h` px plot.
fn equalise(x: Range<f64>, y: Range<f64>, w: u32, h: u32) -> (Range<f64>, Range<f64>) {
    let (w, h) = (f64::from(w.max(1)), f64::from(h.max(1)));
    let per_px = ((x.end - x.start) / w).max((y.end - y.start) / h);
    let around = |r: Range<f64>, px: f64| {
        let mid = 0.5 * (r.start + r.end);
        let half = 0.5 * per_px * px;
        mid - half..mid + half
    };
    (around(x, w), around(y, h))
}

/// Tick labels for a log axis: decades as powers of ten, other ticks in short
/// exponent form, so labels stay narrow whatever the magnitude.
fn log_tick_label(v: &f64) -> String {
    let v = *v;
    if !(v > 0.0 && v.is_finite()) {
        return String::new();
    }
    // The small nudge keeps values computed as 0.999…e-3 in the right decade.
    let exp = (v.log10() + 1e-9).floor();
    let mantissa = (v / 10f64.powf(exp) * 10.0).round() / 10.0;
    let exp = exp as i32;
    if (mantissa - 1.0).abs() < 1e-9 {
        format!("10{}", superscript(exp))
    } else {
        format!("{mantissa}e{exp}")
    }
}

fn superscript(n: i32) -> String {
    const DIGITS: [char; 10] = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
    let mut s = String::new();
    if n < 0 {
        s.push('⁻');
    }
    for c in n.unsigned_abs().to_string().chars() {
        s.push(DIGITS[c.to_digit(10).unwrap_or(0) as usize]);
    }
    s
}

/// The chart every drawing step works on: a linear x axis and a linear or log y axis
/// (`YC`, the y coordinate's type).
type Chart<'a, 'b, YC> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, YC>>;

/// What a drawing step returns: plotters' error when the backend fails.
type DrawResult<T = ()> =
    Result<T, DrawingAreaErrorKind<<BitMapBackend<'static> as DrawingBackend>::ErrorType>>;

/// Draws mesh, series, vertical lines, markers and legend into `area`, in that order, so
/// later layers sit on top. It is generic over the y axis so the linear and log charts
/// share one body.
fn draw_chart<Y>(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    figure: &Figure,
    layout: &Layout,
    x_range: Range<f64>,
    y_spec: Y,
    y_formatter: Option<&dyn Fn(&f64) -> String>,
) -> DrawResult
where
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let mut chart = layout.builder(area).build_cartesian_2d(x_range, y_spec)?;
    draw_mesh(&mut chart, figure, layout, y_formatter)?;
    let any_label = draw_series(&mut chart, figure, layout)?;
    let notes = NotePlacer::new(area, &chart, layout);
    draw_vertical_lines(&mut chart, figure, layout, &notes)?;
    draw_markers(&mut chart, figure, layout, &notes)?;
    if any_label {
        draw_legend(&mut chart, layout)?;
    }
    Ok(())
}

/// Grid, tick labels (through `y_formatter` when given) and axis descriptions.
fn draw_mesh<YC>(
    chart: &mut Chart<'_, '_, YC>,
    figure: &Figure,
    layout: &Layout,
    y_formatter: Option<&dyn Fn(&f64) -> String>,
) -> DrawResult
where
    YC: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let tick_font = (FONT_FAMILY, layout.tick_px).into_font();
    let desc_font = (FONT_FAMILY, layout.desc_px).into_font();
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(&figure.x_label)
        .y_desc(&figure.y_label)
        .label_style(tick_font)
        .axis_desc_style(desc_font)
        .bold_line_style(BLACK.mix(0.15))
        .light_line_style(BLACK.mix(0.05));
    if let Some(f) = y_formatter {
        mesh.y_label_formatter(f);
    }
    mesh.draw()
}

/// Every series as lines in its palette colour, with a dot for each point isolated between
/// gaps, registering labelled ones for the legend; says whether any series has a label.
fn draw_series<YC>(
    chart: &mut Chart<'_, '_, YC>,
    figure: &Figure,
    layout: &Layout,
) -> DrawResult<bool>
where
    YC: Ranged<ValueType = f64>,
{
    let log_y = figure.log_y;
    let mut any_label = false;
    for (i, series) in figure.series.iter().enumerate() {
        let colour = series_colour(i);
        let style = colour.stroke_width(layout.line_width);
        let pieces = split_and_thin(&series.points, log_y, |p| chart.backend_coord(p));
        let lines = pieces
            .iter()
            .filter(|p| p.len() > 1)
            .map(|p| PathElement::new(p.clone(), style));
        let drawn = chart.draw_series(lines)?;
        if !series.label.is_empty() {
            any_label = true;
            let legend_width = layout.line_width;
            drawn.label(series.label.as_str()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(legend_width))
            });
        }
        // A point isolated between gaps has no line to be part of; a dot
        // keeps it from vanishing.
        let dots = pieces
            .iter()
            .filter(|p| p.len() == 1)
            .map(|p| Circle::new(p[0], layout.line_width.max(2), colour.filled()));
        chart.draw_series(dots)?;
    }
    Ok(any_label)
}

/// Places the text notes of vertical lines and markers inside the plot.
struct NotePlacer<'a, 'b> {
    area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    font: FontDesc<'static>,
    /// Pixel x of the plot's right edge.
    plot_right: i32,
}

impl<'a, 'b> NotePlacer<'a, 'b> {
    fn new<YC: Ranged<ValueType = f64>>(
        area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
        chart: &Chart<'_, '_, YC>,
        layout: &Layout,
    ) -> Self {
        let x_now = chart.x_range();
        let y_now = chart.y_range();
        Self {
            area,
            font: (FONT_FAMILY, layout.note_px).into_font(),
            plot_right: chart.backend_coord(&(x_now.end, y_now.start)).0,
        }
    }

    /// Side and pixel offset for `text` beside `anchor_px`. A label goes right of its
    /// anchor unless it would run past the plot's right edge, then left of it, so it is
    /// never cut off by the frame.
    fn place(&self, anchor_px: i32, gap: i32, text: &str) -> (HPos, i32) {
        let width = self
            .area
            .estimate_text_size(text, &TextStyle::from(self.font.clone()))
            .map_or(0, |(w, _)| w as i32);
        if anchor_px + gap + width <= self.plot_right {
            (HPos::Left, gap)
        } else {
            (HPos::Right, -gap)
        }
    }

    /// The notes' text style, anchored at `h` horizontally and `v` vertically.
    fn style(&self, h: HPos, v: VPos) -> TextStyle<'static> {
        TextStyle::from(self.font.clone()).pos(Pos::new(h, v))
    }
}

/// Dashed vertical lines across the whole plot, each labelled at its top.
fn draw_vertical_lines<YC>(
    chart: &mut Chart<'_, '_, YC>,
    figure: &Figure,
    layout: &Layout,
    notes: &NotePlacer<'_, '_>,
) -> DrawResult
where
    YC: Ranged<ValueType = f64>,
{
    let y_now = chart.y_range();
    let line_style = BLACK.mix(0.7).stroke_width(layout.line_width.max(1));
    for (x, label) in &figure.vertical_lines {
        if !usable(*x) {
            continue;
        }
        let (x, label) = (*x, label.as_str());
        chart.draw_series(DashedLineSeries::new(
            vec![(x, y_now.start), (x, y_now.end)],
            (6 * layout.line_width) as i32,
            (4 * layout.line_width) as i32,
            line_style,
        ))?;
        if !label.is_empty() {
            let (h, dx) = notes.place(chart.backend_coord(&(x, y_now.end)).0, 4, label);
            let style = notes.style(h, VPos::Top);
            chart.draw_series(std::iter::once(
                EmptyElement::at((x, y_now.end)) + Text::new(label.to_string(), (dx, 4), style),
            ))?;
        }
    }
    Ok(())
}

/// Labelled black dots, e.g. robot positions at the formation switch.
fn draw_markers<YC>(
    chart: &mut Chart<'_, '_, YC>,
    figure: &Figure,
    layout: &Layout,
    notes: &NotePlacer<'_, '_>,
) -> DrawResult
where
    YC: Ranged<ValueType = f64>,
{
    for m in &figure.markers {
        if !drawable(m.x, m.y, figure.log_y) {
            continue;
        }
        let gap = layout.marker_radius + 3;
        let (h, dx) = notes.place(chart.backend_coord(&(m.x, m.y)).0, gap, &m.label);
        let style = notes.style(h, VPos::Bottom);
        chart.draw_series(std::iter::once(
            EmptyElement::at((m.x, m.y))
                // A white rim keeps the dot visible on top of a line of any colour.
                + Circle::new((0, 0), layout.marker_radius + 2, WHITE.filled())
                + Circle::new((0, 0), layout.marker_radius, BLACK.filled())
                + Text::new(m.label.clone(), (dx, -2), style),
        ))?;
    }
    Ok(())
}

/// The legend of the labelled series, top right.
fn draw_legend<'a, 'b: 'a, YC>(chart: &mut Chart<'a, 'b, YC>, layout: &Layout) -> DrawResult
where
    YC: Ranged<ValueType = f64>,
{
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font((FONT_FAMILY, layout.tick_px).into_font())
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.5))
        .draw()
}

/// Splits `points` into runs of drawable points (a skipped point breaks the
/// line) and thins each run for drawing.
///
/// Within a run, consecutive points that land in the same pixel column are
/// reduced to the first, the lowest, the highest and the last of them, in
/// their original order. That draws the same pixels as the full run (the
/// column's vertical extent and its entry and exit points are kept), so
/// spikes stay visible while a 50 000-point series costs a few thousand
/// segments. Columns are tracked as a path, not as a sort by x, so this is
/// also right for trajectories that double back.
fn split_and_thin(
    points: &[(f64, f64)],
    log_y: bool,
    to_px: impl Fn(&(f64, f64)) -> (i32, i32),
) -> Vec<Vec<(f64, f64)>> {
    let mut pieces = Vec::new();
    let mut current: Vec<(f64, f64)> = Vec::new();
    let mut column: Option<Column> = None;
    for (idx, &p) in points.iter().enumerate() {
        if !drawable(p.0, p.1, log_y) {
            if let Some(c) = column.take() {
                c.flush(points, &mut current);
            }
            if !current.is_empty() {
                pieces.push(std::mem::take(&mut current));
            }
            continue;
        }
        let (px, py) = to_px(&p);
        match column.as_mut() {
            Some(c) if c.px == px => c.add(idx, py),
            _ => {
                if let Some(c) = column.take() {
                    c.flush(points, &mut current);
                }
                column = Some(Column::new(px, idx, py));
            }
        }
    }
    if let Some(c) = column.take() {
        c.flush(points, &mut current);
    }
    if !current.is_empty() {
        pieces.push(current);
    }
    pieces
}

/// The points of one run that fall into the same pixel column, by index.
struct Column {
    px: i32,
    first: usize,
    last: usize,
    /// (index, pixel y) of the topmost and bottommost points.
    top: (usize, i32),
    bottom: (usize, i32),
}

impl Column {
    fn new(px: i32, idx: usize, py: i32) -> Self {
        Self {
            px,
            first: idx,
            last: idx,
            top: (idx, py),
            bottom: (idx, py),
        }
    }

    fn add(&mut self, idx: usize, py: i32) {
        self.last = idx;
        if py < self.top.1 {
            self.top = (idx, py);
        }
        if py > self.bottom.1 {
            self.bottom = (idx, py);
        }
    }

    fn flush(self, points: &[(f64, f64)], out: &mut Vec<(f64, f64)>) {
        let mut idx = [self.first, self.top.0, self.bottom.0, self.last];
        idx.sort_unstable();
        let mut prev = None;
        for i in idx {
            if prev != Some(i) {
                out.push(points[i]);
                prev = Some(i);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh directory under the system temp dir, unique per test and
    /// process so parallel test runs do not trample each other's files.
    fn scratch_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("gcs-plot-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("create scratch dir");
        dir
    }

    /// Twenty series get twenty different colours; the eleventh is the first's, lighter.
    #[test]
    fn twenty_series_get_twenty_colours() {
        let colours: Vec<(u8, u8, u8)> = (0..20)
            .map(|i| {
                let RGBColor(r, g, b) = series_colour(i);
                (r, g, b)
            })
            .collect();
        let distinct: std::collections::BTreeSet<_> = colours.iter().collect();
        assert_eq!(distinct.len(), 20, "{colours:?}");
        let (RGBColor(r0, g0, b0), RGBColor(r1, g1, b1)) = (series_colour(0), series_colour(10));
        assert!(r1 >= r0 && g1 >= g0 && b1 >= b0 && (r1, g1, b1) != (r0, g0, b0));
        // Past twenty they come round again.
        let (RGBColor(r2, g2, b2), RGBColor(r0, g0, b0)) = (series_colour(20), series_colour(0));
        assert_eq!((r2, g2, b2), (r0, g0, b0));
    }

    /// Width and height from a PNG's IHDR chunk, after checking the signature.
    fn png_size(bytes: &[u8]) -> (u32, u32) {
        assert!(bytes.len() > 24, "file too short for a PNG header");
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
        assert_eq!(&bytes[12..16], b"IHDR", "first chunk must be IHDR");
        let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
        (be(&bytes[16..20]), be(&bytes[20..24]))
    }

    fn error_norm_figure() -> Figure {
        let t = |i: usize| i as f64 * 0.01;
        Figure {
            title: "Formation error".into(),
            x_label: "time [s]".into(),
            y_label: "error [m]".into(),
            series: vec![
                Series {
                    label: "follower 1".into(),
                    points: (0..3000).map(|i| (t(i), (-t(i) / 5.0).exp())).collect(),
                },
                Series {
                    label: "follower 2".into(),
                    // Zero and NaN must be skipped on a log axis, not panic.
                    points: (0..3000)
                        .map(|i| match i {
                            10 => (t(i), 0.0),
                            20 => (t(i), f64::NAN),
                            _ => (t(i), 0.5 * (-t(i) / 2.0).exp()),
                        })
                        .collect(),
                },
            ],
            vertical_lines: vec![(15.0, "formation switch".into())],
            markers: vec![Marker {
                label: "switch".into(),
                x: 15.0,
                y: 0.05,
            }],
            log_y: true,
            equal_aspect: false,
        }
    }

    #[test]
    fn renders_log_figure_as_png_of_requested_size() {
        let dir = scratch_dir("log");
        let path = dir.join("error.png");
        render_png(&path, &error_norm_figure(), 640, 480).expect("render");
        let bytes = std::fs::read(&path).expect("png written");
        assert_eq!(png_size(&bytes), (640, 480));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn degenerate_figures_render_without_panicking() {
        let dir = scratch_dir("degenerate");
        let nan = Series {
            label: "all NaN".into(),
            points: vec![(f64::NAN, 1.0), (2.0, f64::NAN), (f64::INFINITY, 3.0)],
        };
        let cases = [
            Figure::default(),
            Figure {
                series: vec![nan.clone()],
                vertical_lines: vec![(f64::NAN, "nowhere".into())],
                markers: vec![Marker {
                    label: "nowhere".into(),
                    x: f64::NAN,
                    y: 0.0,
                }],
                log_y: true,
                ..Figure::default()
            },
            Figure {
                series: vec![nan, Series::default()],
                equal_aspect: true,
                ..Figure::default()
            },
            Figure {
                title: "one point, constant".into(),
                series: vec![Series {
                    label: "dot".into(),
                    points: vec![(3.0, 3.0)],
                }],
                equal_aspect: true,
                ..Figure::default()
            },
        ];
        for (i, figure) in cases.iter().enumerate() {
            let path = dir.join(format!("case{i}.png"));
            render_png(&path, figure, 320, 240).expect("degenerate figure renders");
            let bytes = std::fs::read(&path).expect("png written");
            assert_eq!(png_size(&bytes), (320, 240));
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn bad_requests_are_clear_errors() {
        let dir = scratch_dir("errors");
        let figure = Figure::default();
        assert!(matches!(
            render_png(&dir.join("a.png"), &figure, 0, 480),
            Err(PlotError::InvalidSize { .. })
        ));
        assert!(matches!(
            render_png(&dir.join("a.jpg"), &figure, 640, 480),
            Err(PlotError::NotPng(_))
        ));
        let missing = dir.join("no-such-dir").join("a.png");
        assert!(matches!(
            render_png(&missing, &figure, 640, 480),
            Err(PlotError::Draw { .. })
        ));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn thinning_keeps_spikes_and_breaks_at_gaps() {
        // 50 000 flat points, 100 per pixel column, with one spike and one NaN.
        let mut points: Vec<(f64, f64)> = (0..50_000).map(|i| (f64::from(i), 0.0)).collect();
        points[12_345].1 = 100.0;
        points[30_000].1 = f64::NAN;
        let to_px = |p: &(f64, f64)| ((p.0 / 100.0) as i32, -(p.1 as i32));
        let pieces = split_and_thin(&points, false, to_px);
        assert_eq!(pieces.len(), 2, "the NaN splits the line in two");
        let kept: usize = pieces.iter().map(Vec::len).sum();
        assert!(
            kept <= 4 * 501,
            "at most four points per column, kept {kept}"
        );
        assert!(pieces[0].contains(&(12_345.0, 100.0)), "spike kept");
        assert_eq!(pieces[0].first(), Some(&(0.0, 0.0)));
        assert_eq!(pieces[1].last(), Some(&(49_999.0, 0.0)));
    }

    #[test]
    fn equal_aspect_gives_same_units_per_pixel() {
        let (x, y) = equalise(0.0..10.0, 0.0..1.0, 800, 400);
        let per_px_x = (x.end - x.start) / 800.0;
        let per_px_y = (y.end - y.start) / 400.0;
        assert!((per_px_x - per_px_y).abs() < 1e-12);
        assert!(
            (x.end - x.start - 10.0).abs() < 1e-12,
            "wider axis unchanged"
        );
        assert!((0.5 * (y.start + y.end) - 0.5).abs() < 1e-12, "centre kept");
    }

    #[test]
    fn log_ticks_are_compact() {
        assert_eq!(log_tick_label(&1e-3), "10⁻³");
        assert_eq!(log_tick_label(&100.0), "10²");
        assert_eq!(log_tick_label(&0.30000000000000004), "3e-1");
        assert_eq!(log_tick_label(&0.0), "");
    }
}
