//! Numbered labels that a model can read.
//!
//! A VLM can only choose a number it can read. Drawn where their points are, in index order, a
//! round's 20 candidate labels cover each other's digits as soon as the candidates crowd (rounds
//! 2-4 of the sampler), and the first-drawn label, the highest-weight candidate, ends up under
//! the others. So every label of an image goes through [`place`]: in priority order (the caller's
//! order: the chosen direction first, then the arrow numbers, then candidates by index), each
//! takes the first free spot on rings around where it is wanted, never overlapping a placed label
//! or covering another label's point, and fully inside the image. A label that refers to a point
//! and had to move gets a dot at the point and a leader line to its disc.
//!
//! After drawing, [`check`] verifies what the model will see: each label's disc, re-rendered
//! alone, must match the image pixel for pixel (its digits are not overdrawn and it is not cut
//! by the image edge), its digits must be at least [`Legibility::min_digit_px`] tall, and their
//! contrast with the disc at least [`Legibility::min_contrast`] (WCAG 2's ratio). The renderers
//! run the check on every image they draw with [`LabelLayout::Placed`] and refuse an image that
//! fails it, naming the label; with [`LabelLayout::AtPoints`] (the drawing before labels were
//! placed: numbers where their points are, kept to measure the difference) the check only
//! counts.

use serde::{Deserialize, Serialize};

use crate::canvas::{BLACK, Canvas, LabelSpec, WHITE, contrast_ratio, ink_for, place_labels};
use crate::error::ProjectionError;
use crate::font;

/// How the labels of an image are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LabelLayout {
    /// No label covers another's number or another label's point; moved labels get a leader
    /// line; every label is checked legible.
    #[default]
    Placed,
    /// Each number where its point is, in order, as before the labels were placed (numbers may
    /// cover each other). Only to measure what placing changes; the check then counts.
    AtPoints,
}

/// The point a label's number refers to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Referent {
    pub at: [f64; 2],
    /// Radius of the point's mark that other labels must leave visible, pixels.
    pub mark_radius: f64,
    /// Whether the label may sit on its own point (its disc then marks the point: the map's
    /// candidates); false when the caller draws a mark the label must stay beside (keypoints).
    pub may_cover: bool,
}

/// A label to place: its look and where it is wanted (`spec.at`), and what it refers to.
#[derive(Debug, Clone, PartialEq)]
pub struct Label {
    pub spec: LabelSpec,
    pub referent: Option<Referent>,
}

impl Label {
    /// A label wanted near `spec.at`, referring to no particular point (an arrow's number).
    pub fn near(spec: LabelSpec) -> Label {
        Label { spec, referent: None }
    }
}

/// A placed label.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedLabel {
    pub label: Label,
    pub centre: [f64; 2],
    /// Whether a dot marks the point and a leader line joins it to the disc.
    pub leader: bool,
}

impl PlacedLabel {
    pub fn radius(&self) -> f64 {
        self.label.spec.radius()
    }
}

/// Radius of the dot marking a moved label's point, pixels.
pub const DOT_RADIUS_PX: f64 = 3.0;
/// Gap between two labels' discs, pixels.
const GAP_PX: f64 = 1.0;
/// Ring spacing of the search, pixels.
const RING_STEP_PX: f64 = 2.0;
/// Directions tried on each ring.
const RING_DIRECTIONS: usize = 16;

/// Places `labels` (priority order) in a `width` x `height` image.
pub fn place(
    width: u32,
    height: u32,
    labels: &[Label],
    layout: LabelLayout,
) -> Result<Vec<PlacedLabel>, ProjectionError> {
    match layout {
        LabelLayout::AtPoints => Ok(at_points(width, height, labels)),
        LabelLayout::Placed => {
            let mut placed: Vec<PlacedLabel> = Vec::with_capacity(labels.len());
            for (i, label) in labels.iter().enumerate() {
                let found = search(width, height, labels, i, &placed, true)
                    .or_else(|| search(width, height, labels, i, &placed, false))
                    .ok_or_else(|| ProjectionError::LabelsDoNotFit {
                        label: label.spec.text.clone(),
                        labels: labels.len(),
                        width,
                        height,
                    })?;
                placed.push(found);
            }
            Ok(placed)
        }
    }
}

/// The drawing before placement: labels without a point pushed apart ([`place_labels`]), each
/// label with a point at its wanted centre.
fn at_points(width: u32, height: u32, labels: &[Label]) -> Vec<PlacedLabel> {
    let free: Vec<LabelSpec> = labels.iter().filter(|l| l.referent.is_none()).map(|l| l.spec.clone()).collect();
    let mut pushed = place_labels(width, height, &free).into_iter();
    labels
        .iter()
        .map(|l| {
            let centre = match l.referent {
                None => pushed.next().unwrap_or(l.spec.at),
                Some(_) => l.spec.at,
            };
            PlacedLabel { label: l.clone(), centre, leader: false }
        })
        .collect()
}

/// The first free spot for label `i`; `strict` also keeps leader lines clear of labels.
fn search(
    width: u32,
    height: u32,
    labels: &[Label],
    i: usize,
    placed: &[PlacedLabel],
    strict: bool,
) -> Option<PlacedLabel> {
    let label = &labels[i];
    let r = label.spec.radius();
    let (w, h) = (width as f64, height as f64);
    if 2.0 * r > w || 2.0 * r > h {
        return None;
    }
    let inside = |c: [f64; 2]| c[0] >= r && c[1] >= r && c[0] <= w - r && c[1] <= h - r;
    let point = label.referent.map(|p| p.at);
    let free = |c: [f64; 2]| {
        if !inside(c) {
            return false;
        }
        if placed.iter().any(|p| dist(p.centre, c) < p.radius() + r + GAP_PX) {
            return false;
        }
        // Every other label's point stays visible, placed or not yet.
        let covers_point = labels.iter().enumerate().any(|(j, other)| {
            j != i && other.referent.is_some_and(|p| dist(p.at, c) < r + p.mark_radius.max(DOT_RADIUS_PX) + GAP_PX)
        });
        if covers_point {
            return false;
        }
        // Its own mark too, when the label must stay beside it.
        if let Some(p) = label.referent
            && !p.may_cover
            && dist(p.at, c) < r + p.mark_radius + GAP_PX
        {
            return false;
        }
        if strict {
            // Leader lines neither cross a placed label nor pass under this one.
            if let Some(p) = point
                && dist(p, c) > r
                && placed.iter().any(|q| segment_distance(p, c, q.centre) < q.radius())
            {
                return false;
            }
            let crosses = placed.iter().any(|q| {
                q.leader && q.label.referent.is_some_and(|p| segment_distance(p.at, q.centre, c) < r + GAP_PX)
            });
            if crosses {
                return false;
            }
        }
        true
    };
    let make =
        |c: [f64; 2]| PlacedLabel { label: label.clone(), centre: c, leader: point.is_some_and(|p| dist(p, c) > r) };

    // First choice: where it is wanted (a candidate's own point), pulled inside the image.
    let wanted = [label.spec.at[0].clamp(r, w - r), label.spec.at[1].clamp(r, h - r)];
    if free(wanted) {
        return Some(make(wanted));
    }
    // Then rings around the point it refers to (or where it was wanted), nearest first; the
    // first ring just clears the point's mark. Directions start up-right and alternate around it.
    let (origin, first) = match label.referent {
        Some(p) => (p.at, r + p.mark_radius.max(DOT_RADIUS_PX) + GAP_PX + 1.0),
        None => (label.spec.at, RING_STEP_PX),
    };
    let last = w.hypot(h);
    let start = -std::f64::consts::FRAC_PI_4;
    let step = std::f64::consts::TAU / RING_DIRECTIONS as f64;
    let mut d = first;
    while d <= last {
        for k in 0..RING_DIRECTIONS {
            let turn = if k % 2 == 0 { (k / 2) as f64 } else { -(k.div_ceil(2) as f64) };
            let a = start + turn * step;
            let c = [origin[0] + d * a.cos(), origin[1] + d * a.sin()];
            if free(c) {
                return Some(make(c));
            }
        }
        d += RING_STEP_PX;
    }
    None
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Distance from `p` to the segment a-b.
fn segment_distance(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 { (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
    dist(p, [a[0] + t * dx, a[1] + t * dy])
}

/// Draws placed labels: leader lines first (a black line on a white halo, readable on any
/// background), then the dots at their points, then the discs in order.
pub fn draw(canvas: &mut Canvas, placed: &[PlacedLabel]) -> Result<(), ProjectionError> {
    let leaders: Vec<([f64; 2], [f64; 2])> =
        placed.iter().filter(|p| p.leader).filter_map(|p| p.label.referent.map(|q| (q.at, p.centre))).collect();
    for &(from, to) in &leaders {
        canvas.thick_line(from, to, 3.0, WHITE, false);
    }
    for &(from, to) in &leaders {
        canvas.thick_line(from, to, 1.0, BLACK, false);
    }
    for p in placed.iter().filter(|p| p.leader) {
        if let Some(q) = p.label.referent.filter(|q| q.may_cover) {
            canvas.fill_disc(q.at[0], q.at[1], DOT_RADIUS_PX, BLACK, 1.0);
            canvas.fill_disc(q.at[0], q.at[1], DOT_RADIUS_PX - 1.5, WHITE, 1.0);
        }
    }
    for p in placed {
        draw_one(canvas, &p.label.spec, p.centre)?;
    }
    Ok(())
}

/// One label's disc: the coloured rim (if any), the black rim, the fill and the number.
fn draw_one(canvas: &mut Canvas, spec: &LabelSpec, centre: [f64; 2]) -> Result<(), ProjectionError> {
    if let Some(rim) = spec.rim {
        canvas.fill_disc(centre[0], centre[1], spec.radius(), rim, 1.0);
    }
    canvas.label(&spec.text, centre[0], centre[1], spec.scale, spec.fill)?;
    Ok(())
}

/// What legible means.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Legibility {
    /// Minimum digit height, pixels (the font's 7 rows at scale 1).
    pub min_digit_px: u32,
    /// Minimum contrast ratio between the digits and their disc (WCAG 2: 4.5 for body text).
    pub min_contrast: f64,
}

impl Default for Legibility {
    fn default() -> Self {
        Legibility { min_digit_px: font::GLYPH_HEIGHT, min_contrast: 4.5 }
    }
}

/// Why a label is not legible.
#[derive(Debug, Clone, PartialEq)]
pub enum Illegible {
    /// Pixels of its disc (digits or the disc around them) were drawn over by something else.
    Covered {
        pixels: usize,
    },
    /// Part of its disc lies outside the image.
    Cut,
    TooSmall {
        digit_px: u32,
    },
    LowContrast {
        ratio: f64,
    },
}

impl std::fmt::Display for Illegible {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Illegible::Covered { pixels } => write!(f, "{pixels} pixels of its disc are drawn over"),
            Illegible::Cut => write!(f, "its disc is cut by the image edge"),
            Illegible::TooSmall { digit_px } => write!(f, "its digits are {digit_px} px tall"),
            Illegible::LowContrast { ratio } => write!(f, "its digits' contrast with the disc is {ratio:.2}"),
        }
    }
}

/// The check of an image's labels.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LabelReport {
    pub shown: usize,
    /// Each illegible label's text and why (the first reason found).
    pub illegible: Vec<(String, Illegible)>,
}

impl LabelReport {
    /// Labels whose disc another drawing covers (the figure the issue counts).
    pub fn covered(&self) -> usize {
        self.illegible.iter().filter(|(_, why)| matches!(why, Illegible::Covered { .. })).count()
    }

    /// An error naming the first illegible label, if any.
    pub fn require_legible(&self, image: &'static str) -> Result<(), ProjectionError> {
        match self.illegible.first() {
            None => Ok(()),
            Some((label, why)) => Err(ProjectionError::IllegibleLabel {
                image,
                label: label.clone(),
                why: why.to_string(),
                illegible: self.illegible.len(),
                shown: self.shown,
            }),
        }
    }
}

/// Checks every placed label of `canvas` (drawn by [`draw`] or otherwise, at `centre`).
pub fn check(canvas: &Canvas, placed: &[PlacedLabel], rules: &Legibility) -> Result<LabelReport, ProjectionError> {
    let mut report = LabelReport { shown: placed.len(), illegible: Vec::new() };
    for p in placed {
        if let Some(why) = check_one(canvas, &p.label.spec, p.centre, rules)? {
            report.illegible.push((p.label.spec.text.clone(), why));
        }
    }
    Ok(report)
}

fn check_one(
    canvas: &Canvas,
    spec: &LabelSpec,
    centre: [f64; 2],
    rules: &Legibility,
) -> Result<Option<Illegible>, ProjectionError> {
    let outer = spec.radius();
    let (w, h) = (canvas.width as f64, canvas.height as f64);
    if centre[0] - outer < 0.0 || centre[1] - outer < 0.0 || centre[0] + outer > w || centre[1] + outer > h {
        return Ok(Some(Illegible::Cut));
    }
    let digit_px = font::GLYPH_HEIGHT * spec.scale;
    if digit_px < rules.min_digit_px {
        return Ok(Some(Illegible::TooSmall { digit_px }));
    }
    let ratio = contrast_ratio(ink_for(spec.fill), spec.fill);
    if ratio < rules.min_contrast {
        return Ok(Some(Illegible::LowContrast { ratio }));
    }
    // The label alone, on a scratch canvas shifted by whole pixels (so it rasterises the same).
    let (x0, y0) = ((centre[0] - outer).floor() as i64 - 1, (centre[1] - outer).floor() as i64 - 1);
    let side = (2.0 * outer).ceil() as u32 + 3;
    let mut alone = Canvas::new(side, side, BLACK);
    draw_one(&mut alone, spec, [centre[0] - x0 as f64, centre[1] - y0 as f64])?;
    // The inner disc: the fill and the digits (the rims may touch a leader or an arrow).
    let (tw, th) = font::text_size(&spec.text, spec.scale);
    let inner = (tw.max(th) as f64) / 2.0 + 2.0 * spec.scale as f64;
    let mut differing = 0usize;
    for y in 0..side {
        for x in 0..side {
            let (dx, dy) = (x as f64 + 0.5 - (centre[0] - x0 as f64), y as f64 + 0.5 - (centre[1] - y0 as f64));
            if dx * dx + dy * dy > inner * inner {
                continue;
            }
            let (cx, cy) = (x as i64 + x0, y as i64 + y0);
            if cx < 0 || cy < 0 || cx >= canvas.width as i64 || cy >= canvas.height as i64 {
                continue;
            }
            if canvas.get(cx as u32, cy as u32) != alone.get(x, y) {
                differing += 1;
            }
        }
    }
    Ok((differing > 0).then_some(Illegible::Covered { pixels: differing }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn candidate(index: u32, at: [f64; 2]) -> Label {
        Label {
            spec: LabelSpec { text: index.to_string(), at, scale: 1, fill: WHITE, rim: None },
            referent: Some(Referent { at, mark_radius: DOT_RADIUS_PX, may_cover: true }),
        }
    }

    /// 20 candidates within 12 px of each other: the crowd of a late round.
    fn crowd() -> Vec<Label> {
        (1..=20u32)
            .map(|i| {
                let a = i as f64 * 2.4;
                candidate(i, [100.0 + 12.0 * (i as f64 / 20.0) * a.cos(), 80.0 + 12.0 * (i as f64 / 20.0) * a.sin()])
            })
            .collect()
    }

    #[test]
    fn placed_labels_never_overlap_nor_cover_a_point_and_all_pass_the_check() {
        let labels = crowd();
        let placed = place(200, 160, &labels, LabelLayout::Placed).unwrap();
        for (i, a) in placed.iter().enumerate() {
            assert!(a.centre[0] >= a.radius() && a.centre[0] <= 200.0 - a.radius(), "{a:?}");
            for b in &placed[i + 1..] {
                assert!(dist(a.centre, b.centre) >= a.radius() + b.radius(), "{a:?} overlaps {b:?}");
            }
            for l in &labels {
                if l.spec.text != a.label.spec.text {
                    assert!(dist(l.referent.unwrap().at, a.centre) >= a.radius() + DOT_RADIUS_PX, "{a:?} covers {l:?}");
                }
            }
        }
        // Label 1 (the highest weight) is placed first, so it keeps its point if anyone does.
        assert_eq!(placed[0].label.spec.text, "1");
        let mut canvas = Canvas::new(200, 160, [60, 60, 60]);
        draw(&mut canvas, &placed).unwrap();
        let report = check(&canvas, &placed, &Legibility::default()).unwrap();
        assert_eq!(report, LabelReport { shown: 20, illegible: vec![] });

        // The same labels at their points: most are covered, and the check says so.
        let before = place(200, 160, &labels, LabelLayout::AtPoints).unwrap();
        let mut old = Canvas::new(200, 160, [60, 60, 60]);
        draw(&mut old, &before).unwrap();
        let report = check(&old, &before, &Legibility::default()).unwrap();
        assert!(report.covered() >= 15, "{report:?}");
        assert!(report.require_legible("test").is_err());
        // Label 20, drawn last, is on top; label 1 is under all the others.
        assert!(!report.illegible.iter().any(|(t, _)| t == "20"));
        assert!(report.illegible.iter().any(|(t, _)| t == "1"));
    }

    #[test]
    fn the_check_finds_overdrawn_digits_cut_discs_small_digits_and_low_contrast() {
        let label = candidate(7, [50.0, 50.0]);
        let placed = place(100, 100, std::slice::from_ref(&label), LabelLayout::Placed).unwrap();
        let mut canvas = Canvas::new(100, 100, WHITE);
        draw(&mut canvas, &placed).unwrap();
        assert!(check(&canvas, &placed, &Legibility::default()).unwrap().illegible.is_empty());
        // One pixel of a digit overdrawn.
        canvas.blend(50, 50, [200, 0, 0], 1.0);
        let report = check(&canvas, &placed, &Legibility::default()).unwrap();
        assert_eq!(report.illegible, vec![("7".to_string(), Illegible::Covered { pixels: 1 })]);
        // A disc over the edge.
        let edge = [PlacedLabel { centre: [2.0, 50.0], ..placed[0].clone() }];
        assert_eq!(check(&canvas, &edge, &Legibility::default()).unwrap().illegible[0].1, Illegible::Cut);
        // Rules: digits smaller than asked; a fill on which no ink reaches the contrast.
        let strict = Legibility { min_digit_px: 14, ..Legibility::default() };
        assert_eq!(check(&canvas, &placed, &strict).unwrap().illegible[0].1, Illegible::TooSmall { digit_px: 7 });
        let grey = [PlacedLabel {
            label: Label { spec: LabelSpec { fill: [118, 118, 118], ..label.spec.clone() }, ..label.clone() },
            ..placed[0].clone()
        }];
        let fussy = Legibility { min_contrast: 5.0, ..Legibility::default() };
        assert!(matches!(check(&canvas, &grey, &fussy).unwrap().illegible[0].1, Illegible::LowContrast { .. }));
    }

    #[test]
    fn a_label_beside_its_mark_never_covers_it_and_too_many_labels_is_an_error() {
        let mark = Label {
            spec: LabelSpec { text: "3".into(), at: [30.0, 30.0], scale: 2, fill: WHITE, rim: None },
            referent: Some(Referent { at: [30.0, 30.0], mark_radius: 5.0, may_cover: false }),
        };
        let placed = place(100, 100, std::slice::from_ref(&mark), LabelLayout::Placed).unwrap();
        assert!(dist(placed[0].centre, [30.0, 30.0]) >= placed[0].radius() + 5.0);
        // 50 labels in a 40x40 image cannot all be placed: a named error, not a silent overlap.
        let many: Vec<Label> = (1..=50).map(|i| candidate(i, [20.0, 20.0])).collect();
        let err = place(40, 40, &many, LabelLayout::Placed).unwrap_err();
        assert!(matches!(err, ProjectionError::LabelsDoNotFit { labels: 50, .. }), "{err}");
        // Deterministic.
        assert_eq!(place(200, 160, &crowd(), LabelLayout::Placed), place(200, 160, &crowd(), LabelLayout::Placed));
    }
}
