//! The drawn face of `facecast preview`: a front view built from ARKit blendshape weights and
//! the head's rotation, enough to judge lip sync by eye.
//!
//! Features are laid out in face units (the head is 2 wide and 2.6 tall, centred on 0, `u` to
//! the subject's left = the viewer's right, `v` up), lifted onto an ellipsoid so they have a
//! depth, turned with the head about the neck and projected orthographically. A turn (about Y)
//! so moves the features sideways against the outline, a nod (about X) moves them up or down and
//! a tilt (about Z) rotates the whole head.

use facecast_protocol::{arkit_index, Frame, GroupKind};
use glam::{Mat3, Quat, Vec3};
use tiny_skia::{
    Color, FillRule, LineCap, LineJoin, Mask, Paint, Path, PathBuilder, Pixmap, Stroke, Transform,
};

/// FLAME jaw pitch (radians) that opens the jaw as far as `jawOpen` = 1 (the default model's
/// jaw group is 0.3 × jawOpen).
const JAW_PITCH_FULL: f32 = 0.3;
/// How far the chin and the lower lip drop at jawOpen = 1, face units.
const JAW_DROP: f32 = 0.45;
/// Mouth centre (v) and half-width at rest.
const MOUTH_V: f32 = -0.65;
const MOUTH_HALF_WIDTH: f32 = 0.32;
/// Head half-height (v of the crown; the chin is at −this).
const HEAD_V: f32 = 1.3;
/// Where the head turns (face units): at the top of the neck.
const PIVOT: Vec3 = Vec3::new(0.0, -1.4, 0.0);

pub const SKIN: [u8; 3] = [236, 201, 176];
const SKIN_SHADE: [u8; 3] = [214, 176, 150];
const OUTLINE: [u8; 3] = [150, 108, 88];
const HAIR: [u8; 3] = [88, 62, 48];
const LIP: [u8; 3] = [196, 96, 100];
/// The lip seam of a closed mouth: darker than the lips, lighter than the mouth interior.
const LIP_LINE: [u8; 3] = [128, 50, 56];
/// The inside of an open mouth: the darkest thing on the face below the eyes.
pub const MOUTH_INSIDE: [u8; 3] = [34, 8, 14];
const TEETH: [u8; 3] = [242, 238, 228];
const TONGUE: [u8; 3] = [170, 70, 80];
const EYE_WHITE: [u8; 3] = [250, 250, 248];
const IRIS: [u8; 3] = [84, 58, 38];
const PUPIL: [u8; 3] = [18, 14, 12];
const LID: [u8; 3] = [60, 40, 34];
const BROW: [u8; 3] = [96, 66, 50];
pub const BACKGROUND: [u8; 3] = [206, 214, 224];
const SHIRT: [u8; 3] = [92, 112, 146];

/// One frame's face: ARKit weights clamped to [0, 1], per side `[left, right]` (the subject's),
/// and the head's rotation.
#[derive(Clone, Debug, Default)]
pub struct Pose {
    /// Jaw opening: the larger of jawOpen and the jaw group's pitch (as jawOpen).
    pub open: f32,
    pub close: f32,
    pub funnel: f32,
    pub pucker: f32,
    pub roll_upper: f32,
    pub roll_lower: f32,
    pub shrug_upper: f32,
    pub shrug_lower: f32,
    pub press: [f32; 2],
    pub lower_down: [f32; 2],
    pub upper_up: [f32; 2],
    pub smile: [f32; 2],
    pub frown: [f32; 2],
    pub stretch: [f32; 2],
    pub dimple: [f32; 2],
    /// mouthLeft − mouthRight (toward the subject's left).
    pub mouth_shift: f32,
    /// jawLeft − jawRight.
    pub jaw_shift: f32,
    pub tongue_out: f32,
    pub blink: [f32; 2],
    pub squint: [f32; 2],
    pub wide: [f32; 2],
    /// Gaze toward the subject's left (+) and up (+), from eyeLookIn/Out/Up/Down.
    pub look_u: [f32; 2],
    pub look_v: [f32; 2],
    pub brow_inner_up: f32,
    pub brow_down: [f32; 2],
    pub brow_outer_up: [f32; 2],
    pub cheek_puff: f32,
    pub cheek_squint: [f32; 2],
    pub sneer: [f32; 2],
    /// global ∘ neck (FLAME axis-angle, radians).
    pub head: Mat3,
}

impl Pose {
    /// The pose of `frame`; `None` if its layout has no `arkit` group.
    pub fn from_frame(frame: &Frame) -> Option<Pose> {
        let ak = frame.group(GroupKind::Arkit)?;
        let w = |name: &str| {
            let i = arkit_index(name).expect("an ARKit name");
            ak[i].clamp(0.0, 1.0)
        };
        let lr = |stem: &str| [w(&format!("{stem}Left")), w(&format!("{stem}Right"))];
        let rot = |kind| {
            frame
                .group(kind)
                .map(|g| Mat3::from_quat(Quat::from_scaled_axis(Vec3::new(g[0], g[1], g[2]))))
                .unwrap_or(Mat3::IDENTITY)
        };
        let pitch = frame.group(GroupKind::Jaw).map_or(0.0, |j| j[0]);
        let open = w("jawOpen").max((pitch / JAW_PITCH_FULL).clamp(0.0, 1.0));
        let (look_in, look_out) = (lr("eyeLookIn"), lr("eyeLookOut"));
        let (look_up, look_down) = (lr("eyeLookUp"), lr("eyeLookDown"));
        Some(Pose {
            open,
            close: w("mouthClose"),
            funnel: w("mouthFunnel"),
            pucker: w("mouthPucker"),
            roll_upper: w("mouthRollUpper"),
            roll_lower: w("mouthRollLower"),
            shrug_upper: w("mouthShrugUpper"),
            shrug_lower: w("mouthShrugLower"),
            press: lr("mouthPress"),
            lower_down: lr("mouthLowerDown"),
            upper_up: lr("mouthUpperUp"),
            smile: lr("mouthSmile"),
            frown: lr("mouthFrown"),
            stretch: lr("mouthStretch"),
            dimple: lr("mouthDimple"),
            mouth_shift: w("mouthLeft") - w("mouthRight"),
            jaw_shift: w("jawLeft") - w("jawRight"),
            tongue_out: w("tongueOut"),
            blink: lr("eyeBlink"),
            squint: lr("eyeSquint"),
            wide: lr("eyeWide"),
            // The left eye looks out toward +u, the right eye toward −u.
            look_u: [look_out[0] - look_in[0], look_in[1] - look_out[1]],
            look_v: [look_up[0] - look_down[0], look_up[1] - look_down[1]],
            brow_inner_up: w("browInnerUp"),
            brow_down: lr("browDown"),
            brow_outer_up: lr("browOuterUp"),
            cheek_puff: w("cheekPuff"),
            cheek_squint: lr("cheekSquint"),
            sneer: lr("noseSneer"),
            head: rot(GroupKind::Global) * rot(GroupKind::Neck),
        })
    }
}

/// A point in face units (`u` right on screen, `v` up).
#[derive(Clone, Copy, Debug)]
struct P(f32, f32);

/// Face units → pixels: lift onto the head, turn with it, project.
struct View {
    head: Mat3,
    scale: f32,
    cx: f32,
    cy: f32,
}

impl View {
    fn new(pose: &Pose, width: u32, height: u32) -> View {
        let side = width.min(height) as f32;
        View {
            head: pose.head,
            scale: 0.29 * side,
            cx: width as f32 / 2.0,
            cy: height as f32 / 2.0 - 0.06 * side,
        }
    }

    /// Depth of the head's surface at (u, v) (an ellipsoid 2 × 2.6 × 1.9), plus `bulge`.
    fn depth(u: f32, v: f32, bulge: f32) -> f32 {
        0.95 * (1.0 - u * u - (v / HEAD_V).powi(2)).max(0.0).sqrt() + bulge
    }

    /// A point on the face's surface (raised by `bulge`) as pixels.
    fn on(&self, p: P, bulge: f32) -> (f32, f32) {
        self.at(Vec3::new(p.0, p.1, Self::depth(p.0, p.1, bulge)))
    }

    fn at(&self, p: Vec3) -> (f32, f32) {
        let q = self.head * (p - PIVOT) + PIVOT;
        (self.cx + self.scale * q.x, self.cy - self.scale * q.y)
    }

    /// Pixels for a length in face units.
    fn px(&self, len: f32) -> f32 {
        len * self.scale
    }
}

/// Builds a path of projected points: `move`, `line`, `cubic` in face units.
struct Pen<'a> {
    view: &'a View,
    bulge: f32,
    b: PathBuilder,
}

impl<'a> Pen<'a> {
    fn new(view: &'a View, bulge: f32) -> Pen<'a> {
        Pen {
            view,
            bulge,
            b: PathBuilder::new(),
        }
    }
    fn pt(&self, p: P) -> (f32, f32) {
        self.view.on(p, self.bulge)
    }
    fn move_to(&mut self, p: P) {
        let (x, y) = self.pt(p);
        self.b.move_to(x, y);
    }
    fn line_to(&mut self, p: P) {
        let (x, y) = self.pt(p);
        self.b.line_to(x, y);
    }
    fn cubic_to(&mut self, c1: P, c2: P, p: P) {
        let ((x1, y1), (x2, y2), (x, y)) = (self.pt(c1), self.pt(c2), self.pt(p));
        self.b.cubic_to(x1, y1, x2, y2, x, y);
    }
    /// A smooth curve through `pts` (Catmull-Rom as cubics).
    fn smooth(&mut self, pts: &[P], closed: bool) {
        let n = pts.len();
        let get = |i: isize| {
            if closed {
                pts[i.rem_euclid(n as isize) as usize]
            } else {
                pts[i.clamp(0, n as isize - 1) as usize]
            }
        };
        self.move_to(pts[0]);
        let segs = if closed { n } else { n - 1 };
        for i in 0..segs as isize {
            let (p0, p1, p2, p3) = (get(i - 1), get(i), get(i + 1), get(i + 2));
            let c1 = P(p1.0 + (p2.0 - p0.0) / 6.0, p1.1 + (p2.1 - p0.1) / 6.0);
            let c2 = P(p2.0 - (p3.0 - p1.0) / 6.0, p2.1 - (p3.1 - p1.1) / 6.0);
            self.cubic_to(c1, c2, p2);
        }
        if closed {
            self.b.close();
        }
    }
    fn close(&mut self) {
        self.b.close();
    }
    fn finish(self) -> Option<Path> {
        self.b.finish()
    }
}

fn paint(c: [u8; 3]) -> Paint<'static> {
    paint_a(c, 255)
}

fn paint_a(c: [u8; 3], a: u8) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(c[0], c[1], c[2], a);
    p.anti_alias = true;
    p
}

fn stroke(width: f32) -> Stroke {
    Stroke {
        width,
        line_cap: LineCap::Round,
        line_join: LineJoin::Round,
        ..Stroke::default()
    }
}

fn fill(px: &mut Pixmap, path: Option<Path>, c: [u8; 3], mask: Option<&Mask>) {
    if let Some(path) = path {
        px.fill_path(
            &path,
            &paint(c),
            FillRule::Winding,
            Transform::identity(),
            mask,
        );
    }
}

fn line(px: &mut Pixmap, path: Option<Path>, c: [u8; 3], width: f32) {
    if let Some(path) = path {
        px.stroke_path(
            &path,
            &paint(c),
            &stroke(width),
            Transform::identity(),
            None,
        );
    }
}

fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn mean(v: [f32; 2]) -> f32 {
    0.5 * (v[0] + v[1])
}

/// The mouth's shape in face units, from the pose.
struct Mouth {
    /// Corners: [left (+u), right (−u)].
    corner: [P; 2],
    /// Middle of the upper lip's inner edge, and its outer edge (top).
    upper_inner: f32,
    upper_outer: f32,
    /// Middle of the lower lip's inner edge, and its outer edge (bottom).
    lower_inner: f32,
    lower_outer: f32,
    /// Horizontal shift of the whole mouth.
    shift: f32,
    /// How far the chin drops, face units.
    jaw_drop: f32,
}

impl Mouth {
    fn of(p: &Pose) -> Mouth {
        let drop = JAW_DROP * p.open;
        // mouthClose lifts the lower lip back up against the opened jaw (at most as far as
        // the jaw opened): lips meet when mouthClose ≈ jawOpen.
        let seal = JAW_DROP * p.close.min(p.open);
        // Pressed lips (p, b, m) stay shut whatever the lip shapes say; the jaw still opens them.
        let press = mean(p.press);
        let shut = (1.0 - 2.0 * press).max(0.0);
        let up_open = shut * (0.10 * mean(p.upper_up) + 0.05 * p.funnel) - 0.03 * p.shrug_upper;
        let low_open = (drop - seal) + shut * (0.12 * mean(p.lower_down) + 0.07 * p.funnel)
            - 0.03 * p.shrug_lower;
        let (up_open, low_open) = (up_open.max(0.0), low_open.max(0.0));
        let narrow = 1.0 - 0.35 * p.pucker - 0.28 * p.funnel;
        let corner = |s: usize| {
            let sign = if s == 0 { 1.0 } else { -1.0 };
            let half = MOUTH_HALF_WIDTH
                * narrow
                * (1.0 + 0.25 * p.stretch[s] + 0.18 * p.smile[s] + 0.06 * p.dimple[s]);
            let v = MOUTH_V + 0.08 * p.smile[s]
                - 0.07 * p.frown[s]
                - 0.02 * p.stretch[s]
                - 0.4 * low_open
                + 0.25 * up_open;
            P(sign * half, v)
        };
        let fuller = 1.0 + 0.6 * p.pucker + 0.3 * p.funnel;
        let t_up = (0.075 * (1.0 - 0.75 * p.roll_upper - 0.45 * press) * fuller).max(0.012);
        let t_low = (0.095 * (1.0 - 0.75 * p.roll_lower - 0.45 * press) * fuller).max(0.014);
        let upper_inner = MOUTH_V + up_open;
        let lower_inner = MOUTH_V - low_open;
        Mouth {
            corner: [corner(0), corner(1)],
            upper_inner,
            upper_outer: upper_inner + t_up,
            lower_inner,
            lower_outer: lower_inner - t_low,
            shift: 0.1 * p.mouth_shift + 0.12 * p.jaw_shift * 0.5,
            jaw_drop: drop,
        }
    }

    fn gap(&self) -> f32 {
        self.upper_inner - self.lower_inner
    }

    fn shifted(&self, q: P) -> P {
        P(q.0 + self.shift, q.1)
    }

    /// Cubic controls from corner `a` to corner `b` so the curve passes through v = `mid` at
    /// u = its middle (boxier than a parabola: an "O" stays round).
    fn through(&self, a: P, b: P, mid: f32, spread: f32) -> (P, P) {
        let cv = (mid - 0.125 * (a.1 + b.1)) / 0.75;
        let ua = lerp(a.0, b.0, 0.5 - spread);
        let ub = lerp(a.0, b.0, 0.5 + spread);
        (self.shifted(P(ua, cv)), self.shifted(P(ub, cv)))
    }

    /// The inner edge of the upper lip, left corner to right corner.
    fn upper_inner_edge(&self, pen: &mut Pen, start: bool) {
        let [l, r] = self.corner;
        let (c1, c2) = self.through(l, r, self.upper_inner, 0.22);
        if start {
            pen.move_to(self.shifted(l));
        }
        pen.cubic_to(c1, c2, self.shifted(r));
    }

    /// The inner edge of the lower lip, right corner to left corner.
    fn lower_inner_edge(&self, pen: &mut Pen, start: bool) {
        let [l, r] = self.corner;
        let (c1, c2) = self.through(r, l, self.lower_inner, 0.22);
        if start {
            pen.move_to(self.shifted(r));
        }
        pen.cubic_to(c1, c2, self.shifted(l));
    }

    /// The opening between the lips (empty when they meet).
    fn opening(&self, view: &View) -> Option<Path> {
        if self.gap() <= 1e-4 {
            return None;
        }
        let mut pen = Pen::new(view, 0.06);
        self.upper_inner_edge(&mut pen, true);
        self.lower_inner_edge(&mut pen, false);
        pen.close();
        pen.finish()
    }

    fn upper_lip(&self, view: &View) -> Option<Path> {
        let [l, r] = self.corner;
        let top = self.upper_outer;
        let bow = 0.022 * (top - self.upper_inner).min(0.08) / 0.075;
        let mut pen = Pen::new(view, 0.06);
        pen.move_to(self.shifted(l));
        let peak = |s: f32| P(s * 0.3 * l.0.abs().max(r.0.abs()), top);
        let mid = P(0.0, top - bow);
        pen.cubic_to(
            self.shifted(P(lerp(l.0, peak(1.0).0, 0.5), lerp(l.1, top, 0.9))),
            self.shifted(P(peak(1.0).0 + 0.05, top + 0.004)),
            self.shifted(peak(1.0)),
        );
        pen.cubic_to(
            self.shifted(P(peak(1.0).0 - 0.04, top)),
            self.shifted(P(0.04, mid.1)),
            self.shifted(mid),
        );
        pen.cubic_to(
            self.shifted(P(-0.04, mid.1)),
            self.shifted(P(peak(-1.0).0 + 0.04, top)),
            self.shifted(peak(-1.0)),
        );
        pen.cubic_to(
            self.shifted(P(peak(-1.0).0 - 0.05, top + 0.004)),
            self.shifted(P(lerp(r.0, peak(-1.0).0, 0.5), lerp(r.1, top, 0.9))),
            self.shifted(r),
        );
        // Back along the inner edge, right to left.
        let (c1, c2) = self.through(r, l, self.upper_inner, 0.22);
        pen.cubic_to(c1, c2, self.shifted(l));
        pen.close();
        pen.finish()
    }

    fn lower_lip(&self, view: &View) -> Option<Path> {
        let [l, r] = self.corner;
        let mut pen = Pen::new(view, 0.06);
        self.lower_inner_edge(&mut pen, true);
        // Back along the outer edge, left to right.
        let (c1, c2) = self.through(l, r, self.lower_outer, 0.3);
        pen.cubic_to(c1, c2, self.shifted(r));
        pen.close();
        pen.finish()
    }

    /// The seam where closed lips meet.
    fn seam(&self, view: &View) -> Option<Path> {
        let mut pen = Pen::new(view, 0.06);
        self.upper_inner_edge(&mut pen, true);
        pen.finish()
    }
}

/// Draws `pose` over the whole of `px` (background included).
pub fn draw(pose: &Pose, px: &mut Pixmap) {
    let view = View::new(pose, px.width(), px.height());
    let [r, g, b] = BACKGROUND;
    px.fill(Color::from_rgba8(r, g, b, 255));
    let mouth = Mouth::of(pose);
    body(px, &view);
    ears(px, &view);
    head(px, &view, pose, mouth.jaw_drop);
    cheeks(px, &view, pose);
    for s in 0..2 {
        eye(px, &view, pose, s);
        brow(px, &view, pose, s);
    }
    nose(px, &view, pose);
    draw_mouth(px, &view, pose, &mouth);
}

/// Neck and shoulders: they stay put (the head turns on them).
fn body(px: &mut Pixmap, view: &View) {
    let (w, h) = (px.width() as f32, px.height() as f32);
    let s = view.scale;
    let neck_top = view.cy + 0.9 * s;
    let mut b = PathBuilder::new();
    b.move_to(view.cx - 0.42 * s, neck_top);
    b.line_to(view.cx + 0.42 * s, neck_top);
    b.line_to(view.cx + 0.46 * s, h);
    b.line_to(view.cx - 0.46 * s, h);
    b.close();
    fill(px, b.finish(), SKIN_SHADE, None);
    let shoulders = view.cy + 1.55 * s;
    let mut b = PathBuilder::new();
    b.move_to(0.0, h);
    b.line_to(0.0, shoulders + 0.35 * s);
    b.cubic_to(
        0.1 * w,
        shoulders,
        view.cx - 0.6 * s,
        shoulders - 0.05 * s,
        view.cx - 0.4 * s,
        shoulders,
    );
    b.quad_to(view.cx, shoulders + 0.35 * s, view.cx + 0.4 * s, shoulders);
    b.cubic_to(
        view.cx + 0.6 * s,
        shoulders - 0.05 * s,
        0.9 * w,
        shoulders,
        w,
        shoulders + 0.35 * s,
    );
    b.line_to(w, h);
    b.close();
    fill(px, b.finish(), SHIRT, None);
}

fn ears(px: &mut Pixmap, view: &View) {
    for sign in [1.0f32, -1.0] {
        let pts: Vec<P> = (0..16)
            .map(|i| {
                let a = i as f32 / 16.0 * std::f32::consts::TAU;
                P(sign * (0.98 + 0.09 * a.cos()), 0.05 + 0.22 * a.sin())
            })
            .collect();
        let mut pen = Pen::new(view, -0.15);
        pen.smooth(&pts, true);
        let path = pen.finish();
        fill(px, path.clone(), SKIN_SHADE, None);
        line(px, path, OUTLINE, view.px(0.012));
    }
}

/// The head's outline (jaw dropped, cheeks puffed), crown first, clockwise on screen.
fn outline(pose: &Pose, jaw_drop: f32) -> Vec<P> {
    (0..64)
        .map(|i| {
            let a = i as f32 / 64.0 * std::f32::consts::TAU;
            let (mut u, mut v) = (a.sin(), HEAD_V * a.cos());
            if v < 0.0 {
                // A squarer lower half (jaw, a round chin), narrowing toward the chin.
                u = u.signum() * u.abs().powf(0.8) * (1.0 - 0.36 * a.cos().powi(2));
            }
            let jaw = smoothstep(-0.3, -1.0, v);
            let puff = (-((v + 0.55) / 0.3).powi(2)).exp();
            u *= 1.0 + 0.11 * pose.cheek_puff * puff;
            u += 0.06 * pose.jaw_shift * jaw;
            v -= jaw_drop * jaw;
            P(u, v)
        })
        .collect()
}

fn head(px: &mut Pixmap, view: &View, pose: &Pose, jaw_drop: f32) {
    let pts = outline(pose, jaw_drop);
    // The outline sits on the head's rim (depth 0), so features slide across it on a turn.
    let rim = |p: P| view.at(Vec3::new(p.0, p.1, 0.0));
    let mut b = PathBuilder::new();
    let n = pts.len();
    let (x0, y0) = rim(pts[0]);
    b.move_to(x0, y0);
    for i in 0..n {
        let (p0, p1, p2, p3) = (
            pts[(i + n - 1) % n],
            pts[i],
            pts[(i + 1) % n],
            pts[(i + 2) % n],
        );
        let c1 = rim(P(p1.0 + (p2.0 - p0.0) / 6.0, p1.1 + (p2.1 - p0.1) / 6.0));
        let c2 = rim(P(p2.0 - (p3.0 - p1.0) / 6.0, p2.1 - (p3.1 - p1.1) / 6.0));
        let e = rim(p2);
        b.cubic_to(c1.0, c1.1, c2.0, c2.1, e.0, e.1);
    }
    b.close();
    let Some(face) = b.finish() else { return };
    fill(px, Some(face.clone()), SKIN, None);
    // Hair stays inside the outline (the hairline is on the face, which turns past the rim).
    let mut inside = Mask::new(px.width(), px.height()).expect("a pixmap-sized mask");
    inside.fill_path(&face, FillRule::Winding, true, Transform::identity());
    // Hair: the crown, down to a hairline across the forehead.
    let mut hair: Vec<P> = pts[..=12].iter().rev().copied().collect();
    hair.extend(pts[52..].iter().rev().copied());
    // Hairline, from the subject's right temple over to the left one, on the face's surface.
    let hl = [
        P(-0.9, 0.5),
        P(-0.72, 0.72),
        P(-0.35, 0.8),
        P(0.1, 0.76),
        P(0.3, 0.83),
        P(0.7, 0.74),
        P(0.9, 0.5),
    ];
    let mut pen = Pen::new(view, 0.0);
    let first = hair[0];
    let (x, y) = rim(first);
    pen.b.move_to(x, y);
    for q in &hair[1..] {
        let (x, y) = rim(*q);
        pen.b.line_to(x, y);
    }
    let (x, y) = pen.pt(hl[0]);
    pen.b.line_to(x, y);
    for k in 0..hl.len() - 1 {
        let (p0, p1, p2) = (hl[k.saturating_sub(1)], hl[k], hl[k + 1]);
        let p3 = hl[(k + 2).min(hl.len() - 1)];
        pen.cubic_to(
            P(p1.0 + (p2.0 - p0.0) / 6.0, p1.1 + (p2.1 - p0.1) / 6.0),
            P(p2.0 - (p3.0 - p1.0) / 6.0, p2.1 - (p3.1 - p1.1) / 6.0),
            p2,
        );
    }
    pen.close();
    fill(px, pen.finish(), HAIR, Some(&inside));
    line(px, Some(face), OUTLINE, view.px(0.015));
}

fn cheeks(px: &mut Pixmap, view: &View, pose: &Pose) {
    for (s, sign) in [(0usize, 1.0f32), (1, -1.0)] {
        let strength = 0.25 + 0.5 * pose.cheek_puff + 0.3 * pose.cheek_squint[s];
        let a = (40.0 * strength).min(120.0) as u8;
        let c = P(
            sign * 0.55,
            -0.3 + 0.05 * pose.cheek_squint[s] + 0.06 * pose.smile[s],
        );
        let pts: Vec<P> = (0..12)
            .map(|i| {
                let t = i as f32 / 12.0 * std::f32::consts::TAU;
                let r = 0.17 + 0.04 * pose.cheek_puff;
                P(c.0 + r * t.cos(), c.1 + 0.7 * r * t.sin())
            })
            .collect();
        let mut pen = Pen::new(view, 0.0);
        pen.smooth(&pts, true);
        if let Some(path) = pen.finish() {
            px.fill_path(
                &path,
                &paint_a([230, 140, 130], a),
                FillRule::Winding,
                Transform::identity(),
                None,
            );
        }
    }
}

/// Eye `s` (0: the subject's left, on the viewer's right).
fn eye(px: &mut Pixmap, view: &View, pose: &Pose, s: usize) {
    let sign = if s == 0 { 1.0 } else { -1.0 };
    let (cu, cv) = (sign * 0.38, 0.12 + 0.02 * pose.cheek_squint[s]);
    let half_w = 0.15;
    let h = 0.085;
    let open = ((1.0 - pose.blink[s]) * (1.0 - 0.35 * pose.squint[s]) + 0.25 * pose.wide[s])
        .clamp(0.0, 1.3);
    let lower = -0.5 * h * (1.0 - 0.4 * pose.squint[s]);
    let upper = lerp(lower, 1.05 * h, open);
    let inner = P(cu - sign * half_w, cv - 0.005);
    let outer = P(cu + sign * half_w, cv + 0.012);
    let upper_lid = |pen: &mut Pen, start: bool| {
        if start {
            pen.move_to(inner);
        }
        pen.cubic_to(
            P(lerp(inner.0, outer.0, 0.25), cv + upper * 1.33),
            P(lerp(inner.0, outer.0, 0.75), cv + upper * 1.33),
            outer,
        );
    };
    if upper - lower > 0.01 {
        let mut pen = Pen::new(view, 0.0);
        upper_lid(&mut pen, true);
        pen.cubic_to(
            P(lerp(inner.0, outer.0, 0.75), cv + lower * 1.33),
            P(lerp(inner.0, outer.0, 0.25), cv + lower * 1.33),
            inner,
        );
        pen.close();
        let white = pen.finish();
        if let Some(w) = &white {
            fill(px, Some(w.clone()), EYE_WHITE, None);
            let mut mask = Mask::new(px.width(), px.height()).expect("a pixmap-sized mask");
            mask.fill_path(w, FillRule::Winding, true, Transform::identity());
            let centre = P(
                cu + 0.05 * pose.look_u[s],
                cv + 0.015 + 0.035 * pose.look_v[s],
            );
            let (x, y) = view.on(centre, 0.02);
            let iris = PathBuilder::from_circle(x, y, view.px(0.068));
            fill(px, iris, IRIS, Some(&mask));
            let pupil = PathBuilder::from_circle(x, y, view.px(0.03));
            fill(px, pupil, PUPIL, Some(&mask));
            let glint =
                PathBuilder::from_circle(x + view.px(0.022), y - view.px(0.022), view.px(0.012));
            fill(px, glint, [255, 255, 255], Some(&mask));
        }
        let mut pen = Pen::new(view, 0.0);
        pen.move_to(inner);
        pen.cubic_to(
            P(lerp(inner.0, outer.0, 0.25), cv + lower * 1.33),
            P(lerp(inner.0, outer.0, 0.75), cv + lower * 1.33),
            outer,
        );
        line(px, pen.finish(), OUTLINE, view.px(0.008));
    }
    // The upper lid's edge (the whole closed eye when blinking).
    let mut pen = Pen::new(view, 0.0);
    upper_lid(&mut pen, true);
    line(px, pen.finish(), LID, view.px(0.02));
    // Lid crease above, when the eye is open.
    if open > 0.3 {
        let mut pen = Pen::new(view, 0.0);
        let lift = upper + 0.045;
        pen.move_to(P(lerp(inner.0, outer.0, 0.12), cv + 0.6 * lift));
        pen.cubic_to(
            P(lerp(inner.0, outer.0, 0.35), cv + lift * 1.2),
            P(lerp(inner.0, outer.0, 0.7), cv + lift * 1.2),
            P(lerp(inner.0, outer.0, 0.92), cv + 0.7 * lift),
        );
        line(px, pen.finish(), SKIN_SHADE, view.px(0.012));
    }
}

fn brow(px: &mut Pixmap, view: &View, pose: &Pose, s: usize) {
    let sign = if s == 0 { 1.0 } else { -1.0 };
    let down = pose.brow_down[s];
    let inner_up = 0.11 * pose.brow_inner_up - 0.07 * down;
    let outer_up = 0.09 * pose.brow_outer_up[s] - 0.04 * down;
    let base = 0.36;
    let pts = [
        P(sign * (0.15 - 0.03 * down), base + inner_up - 0.01),
        P(sign * 0.32, base + 0.06 + 0.5 * (inner_up + outer_up)),
        P(sign * 0.55, base + 0.01 + outer_up),
    ];
    let mut pen = Pen::new(view, 0.02);
    pen.smooth(&pts, false);
    line(px, pen.finish(), BROW, view.px(0.05));
}

fn nose(px: &mut Pixmap, view: &View, pose: &Pose) {
    let sneer = mean(pose.sneer);
    let tip = -0.28 + 0.02 * sneer;
    // The bridge's shade on one side, then the base: wings and tip.
    let mut pen = Pen::new(view, 0.0);
    pen.smooth(&[P(0.1, 0.05), P(0.11, -0.1), P(0.14, tip + 0.02)], false);
    line(px, pen.finish(), SKIN_SHADE, view.px(0.02));
    let mut pen = Pen::new(view, 0.15);
    pen.smooth(
        &[
            P(-0.15, tip + 0.03),
            P(-0.11, tip - 0.03),
            P(-0.05, tip - 0.02),
            P(0.0, tip - 0.045),
            P(0.05, tip - 0.02),
            P(0.11, tip - 0.03),
            P(0.15, tip + 0.03),
        ],
        false,
    );
    line(px, pen.finish(), OUTLINE, view.px(0.016));
    for sign in [1.0f32, -1.0] {
        let (x, y) = view.on(P(sign * 0.065, tip - 0.018), 0.15);
        let n = PathBuilder::from_oval(
            tiny_skia::Rect::from_xywh(
                x - view.px(0.03),
                y - view.px(0.014),
                view.px(0.06),
                view.px(0.028),
            )
            .unwrap_or(tiny_skia::Rect::from_xywh(x, y, 1.0, 1.0).expect("a rect")),
        );
        fill(px, n, [150, 96, 84], None);
    }
}

fn draw_mouth(px: &mut Pixmap, view: &View, pose: &Pose, m: &Mouth) {
    if let Some(opening) = m.opening(view) {
        fill(px, Some(opening.clone()), MOUTH_INSIDE, None);
        let mut mask = Mask::new(px.width(), px.height()).expect("a pixmap-sized mask");
        mask.fill_path(&opening, FillRule::Winding, true, Transform::identity());
        // Upper teeth under the upper lip, a tongue at the bottom of a wide-open mouth.
        let [l, r] = m.corner;
        let teeth = (0.3 * (m.gap() - 0.03)).clamp(0.0, 0.045);
        let mut pen = Pen::new(view, 0.06);
        let (c1, c2) = m.through(l, r, m.upper_inner, 0.22);
        pen.move_to(m.shifted(l));
        pen.cubic_to(c1, c2, m.shifted(r));
        let (c1, c2) = m.through(r, l, m.upper_inner - teeth, 0.22);
        pen.line_to(m.shifted(P(r.0, r.1 - teeth)));
        pen.cubic_to(
            P(c1.0, c1.1 - teeth * 0.3),
            P(c2.0, c2.1 - teeth * 0.3),
            m.shifted(P(l.0, l.1 - teeth)),
        );
        pen.close();
        fill(px, pen.finish(), TEETH, Some(&mask));
        let tongue_h = (0.22 * m.gap()).min(0.06) + 0.08 * pose.tongue_out;
        let width = 0.6 * (l.0 - r.0).abs() * 0.5;
        let pts: Vec<P> = (0..12)
            .map(|i| {
                let t = i as f32 / 12.0 * std::f32::consts::TAU;
                P(
                    m.shift + width * t.cos(),
                    m.lower_inner + 0.25 * tongue_h + tongue_h * t.sin(),
                )
            })
            .collect();
        let mut pen = Pen::new(view, 0.05);
        pen.smooth(&pts, true);
        fill(px, pen.finish(), TONGUE, Some(&mask));
    } else {
        line(px, m.seam(view), LIP_LINE, view.px(0.012));
    }
    fill(px, m.upper_lip(view), LIP, None);
    fill(px, m.lower_lip(view), LIP, None);
    // The line where the lips meet (or the opening's rim).
    line(px, m.seam(view), LIP_LINE, view.px(0.01));
    if m.gap() > 1e-4 {
        let mut pen = Pen::new(view, 0.06);
        m.lower_inner_edge(&mut pen, true);
        line(px, pen.finish(), LIP_LINE, view.px(0.008));
    }
}
