//! The report's figures, drawn with plotters into PNG files. Each function takes plain data (no tables), so
//! the figures are easy to test; text uses the embedded DejaVu Sans, so a figure is the same on every machine.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

static FONT: &[u8] = include_bytes!("DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// A drawing error, as text (plotters' error types are generic over the backend).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct PlotError(pub String);

fn err<E: std::fmt::Display>(e: E) -> PlotError {
    PlotError(e.to_string())
}

type Res<T = ()> = Result<T, PlotError>;

fn font() {
    REGISTER.call_once(|| {
        assert!(
            register_font("sans-serif", FontStyle::Normal, FONT).is_ok(),
            "the embedded font parses"
        );
    });
}

/// Edge kinds, each drawn in its own colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EdgeKind {
    Plain,
    Stitch,
    Bridge,
}

pub const PLAIN: RGBColor = RGBColor(150, 160, 175);
pub const STITCH: RGBColor = RGBColor(230, 140, 20);
pub const BRIDGE: RGBColor = RGBColor(200, 30, 60);
pub const NODE: RGBColor = RGBColor(40, 90, 170);
pub const KEPT: RGBColor = RGBColor(40, 110, 200);
pub const DROPPED: RGBColor = RGBColor(205, 205, 205);
pub const WALL: RGBColor = RGBColor(90, 90, 90);
pub const EXECUTED: RGBColor = RGBColor(30, 120, 60);
pub const PLANNED: RGBColor = RGBColor(230, 140, 20);

/// Axis-aligned rectangle `[x0, y0, x1, y1]`.
pub type Rect = [f64; 4];

/// A 2-d view: the data range, padded, and the pixel size that keeps x and y at the same scale.
#[derive(Debug, Clone, Copy)]
pub struct View {
    pub x: (f64, f64),
    pub y: (f64, f64),
}

impl View {
    /// The range covering `points` and `rects`, padded by 3 %.
    pub fn covering(points: impl Iterator<Item = (f64, f64)>, rects: &[Rect]) -> View {
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        let mut add = |x: f64, y: f64| {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        };
        for (x, y) in points {
            add(x, y);
        }
        for r in rects {
            add(r[0], r[1]);
            add(r[2], r[3]);
        }
        if x0 > x1 {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        let pad = |a: f64, b: f64| {
            let p = ((b - a) * 0.03).max(1e-6);
            (a - p, b + p)
        };
        View {
            x: pad(x0, x1),
            y: pad(y0, y1),
        }
    }

    /// Pixel size with `width` pixels across and the same scale on both axes (height clamped to 300..1100).
    pub fn size(&self, width: u32) -> (u32, u32) {
        let plot_w = (width - 80) as f64;
        let ratio = (self.y.1 - self.y.0) / (self.x.1 - self.x.0);
        let h = (plot_w * ratio + 90.0).clamp(300.0, 1100.0);
        (width, h as u32)
    }
}

/// A white canvas of `size` pixels drawn into `px` (RGB, row by row); once drawing is done and the area
/// dropped, `save_png` writes it.
fn canvas(px: &mut Vec<u8>, size: (u32, u32)) -> Res<DrawingArea<BitMapBackend<'_>, Shift>> {
    font();
    px.clear();
    px.resize(size.0 as usize * size.1 as usize * 3, 255);
    let area = BitMapBackend::with_buffer(px, size).into_drawing_area();
    area.fill(&WHITE).map_err(err)?;
    Ok(area)
}

/// Encode an RGB canvas as an 8-bit PNG at `path` (the `png` crate: plotters' own encoder would compile the
/// whole `image` crate in for this).
fn save_png(path: &Path, size: (u32, u32), px: &[u8]) -> Res {
    let file = std::fs::File::create(path).map_err(|e| err(format!("{}: {e}", path.display())))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), size.0, size.1);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().map_err(err)?;
    w.write_image_data(px).map_err(err)?;
    w.finish().map_err(err)
}

/// A planar chart over `view` with a caption and axis descriptions.
fn chart<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    view: &View,
    caption: &str,
    xdesc: &str,
    ydesc: &str,
) -> Res<ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>> {
    let mut c = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(50)
        .build_cartesian_2d(view.x.0..view.x.1, view.y.0..view.y.1)
        .map_err(err)?;
    c.configure_mesh()
        .x_desc(xdesc)
        .y_desc(ydesc)
        .light_line_style(RGBColor(238, 238, 238))
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(err)?;
    Ok(c)
}

/// The graph over the environment: walls, edges (plain, stitch links, bridges) and nodes sized by members.
pub struct GraphFigure<'a> {
    pub caption: &'a str,
    pub axes: (&'a str, &'a str),
    pub walls: &'a [Rect],
    /// Node positions.
    pub nodes: &'a [(f64, f64)],
    /// Member counts (circle area grows with them).
    pub members: &'a [u32],
    pub edges: &'a [(u32, u32, EdgeKind)],
}

fn node_radius(n: u32, max: u32) -> i32 {
    (2.0 + 6.0 * (n as f64 / max.max(1) as f64).sqrt()).round() as i32
}

pub fn graph(path: &Path, width: u32, g: &GraphFigure) -> Res<(u32, u32)> {
    let view = View::covering(g.nodes.iter().copied(), g.walls);
    let size = view.size(width);
    let mut px = Vec::new();
    let area = canvas(&mut px, size)?;
    let mut c = chart(&area, &view, g.caption, g.axes.0, g.axes.1)?;
    c.draw_series(
        g.walls
            .iter()
            .map(|r| Rectangle::new([(r[0], r[1]), (r[2], r[3])], WALL.mix(0.35).filled())),
    )
    .map_err(err)?;
    for (kind, colour, width, label) in [
        (EdgeKind::Plain, PLAIN, 1, "edge"),
        (EdgeKind::Stitch, STITCH, 2, "stitch link"),
        (EdgeKind::Bridge, BRIDGE, 3, "bridge"),
    ] {
        let lines: Vec<_> = g
            .edges
            .iter()
            .filter(|e| e.2 == kind)
            .map(|&(a, b, _)| (g.nodes[a as usize], g.nodes[b as usize]))
            .collect();
        let n = lines.len();
        let style = colour.stroke_width(width);
        c.draw_series(
            lines
                .into_iter()
                .map(move |(p, q)| PathElement::new(vec![p, q], style)),
        )
        .map_err(err)?
        .label(format!("{label} ({n})"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
    }
    let max = g.members.iter().copied().max().unwrap_or(1);
    c.draw_series(
        g.nodes
            .iter()
            .zip(g.members)
            .map(|(&p, &n)| Circle::new(p, node_radius(n, max), NODE.mix(0.75).filled())),
    )
    .map_err(err)?
    .label(format!("node ({}; area ∝ members)", g.nodes.len()))
    .legend(|(x, y)| Circle::new((x + 9, y), 4, NODE.filled()));
    legend(&mut c)?;
    area.present().map_err(err)?;
    drop(c);
    drop(area);
    save_png(path, size, &px)?;
    Ok(size)
}

fn legend<'a, 'b: 'a>(
    c: &mut ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
) -> Res {
    c.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(err)
}

/// Kept and dropped states over xy.
pub fn kept_xy(
    path: &Path,
    width: u32,
    caption: &str,
    walls: &[Rect],
    points: &[(f64, f64, bool)],
) -> Res<(u32, u32)> {
    let view = View::covering(points.iter().map(|p| (p.0, p.1)), walls);
    let size = view.size(width);
    let mut px = Vec::new();
    let area = canvas(&mut px, size)?;
    let mut c = chart(&area, &view, caption, "x", "y")?;
    c.draw_series(
        walls
            .iter()
            .map(|r| Rectangle::new([(r[0], r[1]), (r[2], r[3])], WALL.mix(0.35).filled())),
    )
    .map_err(err)?;
    for (kept, colour, label) in [(false, DROPPED, "dropped"), (true, KEPT, "kept")] {
        let n = points.iter().filter(|p| p.2 == kept).count();
        c.draw_series(
            points
                .iter()
                .filter(|p| p.2 == kept)
                .map(|p| Circle::new((p.0, p.1), 1, colour.filled())),
        )
        .map_err(err)?
        .label(format!("{label} ({n} shown)"))
        .legend(move |(x, y)| Circle::new((x + 9, y), 4, colour.filled()));
    }
    legend(&mut c)?;
    area.present().map_err(err)?;
    drop(c);
    drop(area);
    save_png(path, size, &px)?;
    Ok(size)
}

/// Kept (blue) and dropped (grey) states per trajectory: one row per trajectory, one column per step.
pub fn kept_raster(path: &Path, caption: &str, rows: &[Vec<bool>]) -> Res<(u32, u32)> {
    let t_max = rows.iter().map(Vec::len).max().unwrap_or(1).max(1);
    let size = (900, (130 + 6 * rows.len() as u32).clamp(300, 1000));
    let mut px = Vec::new();
    let area = canvas(&mut px, size)?;
    let view = View {
        x: (0.0, t_max as f64),
        y: (0.0, rows.len().max(1) as f64),
    };
    let mut c = chart(
        &area,
        &view,
        caption,
        "t (step in trajectory)",
        "trajectory",
    )?;
    for (kept, colour) in [(false, DROPPED), (true, KEPT)] {
        c.draw_series(rows.iter().enumerate().flat_map(|(i, r)| {
            r.iter()
                .enumerate()
                .filter(move |(_, k)| **k == kept)
                .map(move |(t, _)| {
                    let y = (rows.len() - 1 - i) as f64;
                    Rectangle::new(
                        [(t as f64, y + 0.1), (t as f64 + 1.0, y + 0.9)],
                        colour.filled(),
                    )
                })
        }))
        .map_err(err)?;
    }
    area.present().map_err(err)?;
    drop(c);
    drop(area);
    save_png(path, size, &px)?;
    Ok(size)
}

/// One evaluation task: the graph faintly, every episode's executed path, and episode 0's executed path
/// and the subgoals it was given, with its start and goal.
pub struct TaskFigure<'a> {
    pub caption: &'a str,
    pub walls: &'a [Rect],
    pub nodes: &'a [(f64, f64)],
    /// Executed xy paths, episode 0 first.
    pub episodes: &'a [Vec<(f64, f64)>],
    /// The subgoals episode 0 was steered to, in order (consecutive repeats removed).
    pub planned: &'a [(f64, f64)],
    pub goal: (f64, f64),
}

pub fn task(path: &Path, width: u32, f: &TaskFigure) -> Res<(u32, u32)> {
    let view = View::covering(
        f.nodes
            .iter()
            .copied()
            .chain(f.episodes.iter().flatten().copied())
            .chain([f.goal]),
        f.walls,
    );
    let size = view.size(width);
    let mut px = Vec::new();
    let area = canvas(&mut px, size)?;
    let mut c = chart(&area, &view, f.caption, "x", "y")?;
    c.draw_series(
        f.walls
            .iter()
            .map(|r| Rectangle::new([(r[0], r[1]), (r[2], r[3])], WALL.mix(0.35).filled())),
    )
    .map_err(err)?;
    c.draw_series(
        f.nodes
            .iter()
            .map(|&p| Circle::new(p, 2, NODE.mix(0.25).filled())),
    )
    .map_err(err)?;
    for e in f.episodes.iter().skip(1) {
        c.draw_series(LineSeries::new(e.iter().copied(), EXECUTED.mix(0.18)))
            .map_err(err)?;
    }
    if let Some(e0) = f.episodes.first() {
        c.draw_series(LineSeries::new(
            e0.iter().copied(),
            EXECUTED.stroke_width(2),
        ))
        .map_err(err)?
        .label("episode 0, executed")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], EXECUTED.stroke_width(2)));
    }
    c.draw_series(LineSeries::new(
        f.planned.iter().copied(),
        PLANNED.stroke_width(2),
    ))
    .map_err(err)?
    .label("episode 0, subgoals")
    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], PLANNED.stroke_width(2)));
    c.draw_series(
        f.planned
            .iter()
            .map(|&p| Circle::new(p, 4, PLANNED.filled())),
    )
    .map_err(err)?;
    if let Some(&start) = f.episodes.first().and_then(|e| e.first()) {
        c.draw_series([Circle::new(start, 7, EXECUTED.filled())])
            .map_err(err)?
            .label("start")
            .legend(|(x, y)| Circle::new((x + 9, y), 5, EXECUTED.filled()));
    }
    c.draw_series([TriangleMarker::new(f.goal, 10, BRIDGE.filled())])
        .map_err(err)?
        .label("goal")
        .legend(|(x, y)| TriangleMarker::new((x + 9, y), 6, BRIDGE.filled()));
    legend(&mut c)?;
    area.present().map_err(err)?;
    drop(c);
    drop(area);
    save_png(path, size, &px)?;
    Ok(size)
}

/// One panel of a training figure: a title and named curves over the step.
pub struct Panel<'a> {
    pub title: &'a str,
    pub curves: Vec<(&'a str, Vec<(f64, f64)>)>,
}

const CURVE_COLOURS: [RGBColor; 4] = [NODE, STITCH, EXECUTED, BRIDGE];

/// Training curves, one panel per [`Panel`] side by side.
pub fn curves(path: &Path, caption: &str, panels: &[Panel]) -> Res<(u32, u32)> {
    let size = (380 * panels.len().max(1) as u32 + 40, 360);
    let mut px = Vec::new();
    let root = canvas(&mut px, size)?;
    let area = root.titled(caption, ("sans-serif", 20)).map_err(err)?;
    let cells = area.split_evenly((1, panels.len().max(1)));
    for (panel, cell) in panels.iter().zip(&cells) {
        let pts = || panel.curves.iter().flat_map(|c| c.1.iter().copied());
        let mut view = View::covering(pts(), &[]);
        view.x.0 = view.x.0.max(0.0);
        let mut c = ChartBuilder::on(cell)
            .caption(panel.title, ("sans-serif", 15))
            .margin(10)
            .x_label_area_size(32)
            .y_label_area_size(58)
            .build_cartesian_2d(view.x.0..view.x.1, view.y.0..view.y.1)
            .map_err(err)?;
        c.configure_mesh()
            .x_desc("step")
            .x_labels(5)
            .x_label_formatter(&|v| format!("{v:.0}"))
            .light_line_style(RGBColor(238, 238, 238))
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(err)?;
        for (i, (name, pts)) in panel.curves.iter().enumerate() {
            let colour = CURVE_COLOURS[i % CURVE_COLOURS.len()];
            c.draw_series(LineSeries::new(pts.iter().copied(), colour.stroke_width(2)))
                .map_err(err)?
                .label(*name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                });
        }
        if panel.curves.len() > 1 {
            legend(&mut c)?;
        }
    }
    area.present().map_err(err)?;
    drop(cells);
    drop(area);
    drop(root);
    save_png(path, size, &px)?;
    Ok(size)
}

/// One line of [`errorbars`]: its name and its points (x, mean, standard deviation).
pub type ErrorLine = (String, Vec<(f64, f64, f64)>);

/// Success against one setting of a sweep: per line (the other settings' values), each value's mean over the
/// seeds with a bar of ± one standard deviation.
pub fn errorbars(path: &Path, caption: &str, xdesc: &str, lines: &[ErrorLine]) -> Res<(u32, u32)> {
    let size = (720, 420);
    let mut px = Vec::new();
    let area = canvas(&mut px, size)?;
    let pts = lines.iter().flat_map(|(_, l)| {
        l.iter()
            .flat_map(|&(x, m, s)| [(x, (m - s).max(0.0)), (x, (m + s).min(100.0))])
    });
    let mut view = View::covering(pts, &[]);
    view.y = (0.0, 100.0);
    let mut c = chart(&area, &view, caption, xdesc, "success (%)")?;
    for (i, (name, l)) in lines.iter().enumerate() {
        let colour = CURVE_COLOURS[i % CURVE_COLOURS.len()];
        c.draw_series(LineSeries::new(
            l.iter().map(|&(x, m, _)| (x, m)),
            colour.stroke_width(2),
        ))
        .map_err(err)?
        .label(name.as_str())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2)));
        c.draw_series(l.iter().map(|&(x, m, s)| {
            ErrorBar::new_vertical(
                x,
                (m - s).max(0.0),
                m,
                (m + s).min(100.0),
                colour.filled(),
                8,
            )
        }))
        .map_err(err)?;
    }
    legend(&mut c)?;
    area.present().map_err(err)?;
    drop(c);
    drop(area);
    save_png(path, size, &px)?;
    Ok(size)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_keep_the_aspect() {
        let v = View::covering([(0.0, 0.0), (10.0, 5.0)].into_iter(), &[]);
        let (w, h) = v.size(900);
        assert_eq!(w, 900);
        // 820 px across 10.6 units → 5.3 units is 410 px, plus the margins
        assert!((h as i64 - 500).abs() <= 2, "{h}");
        let empty = View::covering(std::iter::empty(), &[]);
        assert!(empty.x.0 < empty.x.1 && empty.y.0 < empty.y.1);
    }

    #[test]
    fn a_graph_figure_is_a_png_of_its_size() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("g.png");
        let nodes = [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0)];
        let size = graph(
            &p,
            600,
            &GraphFigure {
                caption: "test",
                axes: ("x", "y"),
                walls: &[[-2.0, 2.0, 2.0, 6.0]],
                nodes: &nodes,
                members: &[1, 5, 9],
                edges: &[(0, 1, EdgeKind::Plain), (1, 2, EdgeKind::Bridge)],
            },
        )
        .unwrap();
        let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&p).unwrap()));
        let mut reader = dec.read_info().unwrap();
        let mut px = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut px).unwrap();
        assert_eq!((info.width, info.height), size);
        assert_eq!(info.color_type, png::ColorType::Rgb);
        let distinct: std::collections::BTreeSet<&[u8]> = px.chunks(3).collect();
        assert!(distinct.len() > 10, "{} colours", distinct.len());
    }
}
