//! Reading the kinematic part of an MJCF file: the body tree, hinge and slide joints (axis,
//! anchor, range) and sites, with `<default>` classes, `childclass`, `<compiler angle eulerseq>`
//! and every MJCF orientation form (`quat`, `axisangle`, `euler`, `xyaxes`, `zaxis`).
//!
//! Geometry, inertia, actuators and tendons are left to the simulator. A free joint on a root
//! body is read as "the base is placed by the scene" and dropped; ball joints, `<include>`,
//! `<frame>`, `<replicate>` and `<attach>` are refused with a message naming the element.

use crate::error::{Result, SimError};
use crate::kinematics::{Actuator, Body, Geom, GeomShape, Inertial, Joint, JointKind, Model, Site};
use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector3};
use std::collections::HashMap;

type Attrs = HashMap<String, String>;

struct Ctx<'a> {
    path: &'a str,
    degrees: bool,
    autolimits: bool,
    eulerseq: Vec<char>,
    /// Class name → (parent class, element kind → default attributes).
    classes: HashMap<String, (Option<String>, HashMap<String, Attrs>)>,
}

/// Elements whose attributes `<default>` classes carry.
const DEFAULTED: [&str; 5] = ["joint", "site", "geom", "position", "inertial"];

fn err(path: &str, reason: impl Into<String>) -> SimError {
    SimError::Model {
        path: path.to_string(),
        reason: reason.into(),
    }
}

fn floats(ctx: &Ctx, what: &str, s: &str, n: usize) -> Result<Vec<f64>> {
    let v: std::result::Result<Vec<f64>, _> = s.split_whitespace().map(str::parse::<f64>).collect();
    match v {
        Ok(v) if v.len() == n && v.iter().all(|x| x.is_finite()) => Ok(v),
        _ => Err(err(
            ctx.path,
            format!("{what}=\"{s}\": expected {n} finite numbers"),
        )),
    }
}

fn vec3(ctx: &Ctx, what: &str, s: &str) -> Result<Vector3<f64>> {
    let v = floats(ctx, what, s, 3)?;
    Ok(Vector3::new(v[0], v[1], v[2]))
}

impl Ctx<'_> {
    fn angle(&self, a: f64) -> f64 {
        if self.degrees {
            a.to_radians()
        } else {
            a
        }
    }

    /// The attributes of `kind` (one of [`DEFAULTED`]) from class `class` and its ancestors,
    /// overridden by the element's own.
    fn resolve(&self, kind: &str, class: &str, own: Attrs) -> Result<Attrs> {
        let mut chain = Vec::new();
        let mut c = Some(class.to_string());
        while let Some(name) = c {
            let Some((parent, kinds)) = self.classes.get(&name) else {
                return Err(err(self.path, format!("class \"{name}\" is not defined")));
            };
            if let Some(a) = kinds.get(kind) {
                chain.push(a);
            }
            c = parent.clone();
        }
        let mut out = Attrs::new();
        for attrs in chain.iter().rev() {
            out.extend(attrs.iter().map(|(k, v)| (k.clone(), v.clone())));
        }
        out.extend(own);
        Ok(out)
    }

    /// The orientation an element's attributes give (identity when none).
    fn orientation(&self, what: &str, a: &Attrs) -> Result<UnitQuaternion<f64>> {
        let given: Vec<&str> = ["quat", "axisangle", "euler", "xyaxes", "zaxis"]
            .into_iter()
            .filter(|k| a.contains_key(*k))
            .collect();
        if given.len() > 1 {
            return Err(err(
                self.path,
                format!("{what}: only one orientation may be given, got {given:?}"),
            ));
        }
        if let Some(q) = a.get("quat") {
            let v = floats(self, &format!("{what} quat"), q, 4)?;
            let q = nalgebra::Quaternion::new(v[0], v[1], v[2], v[3]);
            if q.norm() == 0.0 {
                return Err(err(self.path, format!("{what}: quat is zero")));
            }
            return Ok(UnitQuaternion::from_quaternion(q));
        }
        if let Some(s) = a.get("axisangle") {
            let v = floats(self, &format!("{what} axisangle"), s, 4)?;
            let axis = Vector3::new(v[0], v[1], v[2]);
            if axis.norm() == 0.0 {
                return Err(err(self.path, format!("{what}: axisangle axis is zero")));
            }
            return Ok(UnitQuaternion::from_axis_angle(
                &Unit::new_normalize(axis),
                self.angle(v[3]),
            ));
        }
        if let Some(s) = a.get("euler") {
            let v = floats(self, &format!("{what} euler"), s, 3)?;
            let mut q = UnitQuaternion::identity();
            for (i, c) in self.eulerseq.iter().enumerate() {
                let axis = match c.to_ascii_lowercase() {
                    'x' => Vector3::x_axis(),
                    'y' => Vector3::y_axis(),
                    _ => Vector3::z_axis(),
                };
                let r = UnitQuaternion::from_axis_angle(&axis, self.angle(v[i]));
                // Lower case rotates about the moving frame's axes, upper case the fixed ones.
                q = if c.is_ascii_lowercase() { q * r } else { r * q };
            }
            return Ok(q);
        }
        if let Some(s) = a.get("xyaxes") {
            let v = floats(self, &format!("{what} xyaxes"), s, 6)?;
            let x = Vector3::new(v[0], v[1], v[2]);
            let y0 = Vector3::new(v[3], v[4], v[5]);
            let y = y0 - x.normalize() * x.normalize().dot(&y0);
            let z = x.cross(&y);
            if x.norm() == 0.0 || y.norm() == 0.0 || z.norm() == 0.0 {
                return Err(err(self.path, format!("{what}: xyaxes are degenerate")));
            }
            let m = Matrix3::from_columns(&[x.normalize(), y.normalize(), z.normalize()]);
            return Ok(UnitQuaternion::from_rotation_matrix(
                &Rotation3::from_matrix_unchecked(m),
            ));
        }
        if let Some(s) = a.get("zaxis") {
            let z = vec3(self, &format!("{what} zaxis"), s)?;
            if z.norm() == 0.0 {
                return Err(err(self.path, format!("{what}: zaxis is zero")));
            }
            // The minimal rotation taking +z onto the given axis, as MuJoCo defines it.
            return Ok(
                UnitQuaternion::rotation_between(&Vector3::z(), &z.normalize()).unwrap_or_else(
                    || UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
                ),
            );
        }
        Ok(UnitQuaternion::identity())
    }
}

fn attrs(node: roxmltree::Node) -> Attrs {
    node.attributes()
        .map(|a| (a.name().to_string(), a.value().to_string()))
        .collect()
}

fn read_defaults(ctx: &mut Ctx, node: roxmltree::Node, parent: Option<String>) -> Result<()> {
    let name = match node.attribute("class") {
        Some(c) => c.to_string(),
        None if parent.is_none() => "main".to_string(),
        None => return Err(err(ctx.path, "a nested <default> has no class name")),
    };
    let mut kinds = HashMap::new();
    for child in node.children().filter(|c| c.is_element()) {
        let tag = child.tag_name().name();
        if DEFAULTED.contains(&tag) {
            kinds.insert(tag.to_string(), attrs(child));
        }
    }
    ctx.classes.insert(name.clone(), (parent, kinds));
    for child in node
        .children()
        .filter(|c| c.is_element() && c.tag_name().name() == "default")
    {
        read_defaults(ctx, child, Some(name.clone()))?;
    }
    Ok(())
}

/// A non-negative number attribute, or `default` when absent.
fn scalar(ctx: &Ctx, a: &Attrs, what: &str, key: &str, default: f64) -> Result<f64> {
    match a.get(key) {
        None => Ok(default),
        Some(s) => {
            let v = floats(ctx, &format!("{what} {key}"), s, 1)?[0];
            if v < 0.0 {
                return Err(err(ctx.path, format!("{what}: {key}=\"{s}\" is negative")));
            }
            Ok(v)
        }
    }
}

fn read_inertial(ctx: &Ctx, body: &str, a: &Attrs) -> Result<Inertial> {
    let what = format!("body {body} inertial");
    let mass = scalar(ctx, a, &what, "mass", f64::NAN)?;
    if !(mass > 0.0) {
        return Err(err(ctx.path, format!("{what}: needs a positive mass")));
    }
    let pos = match a.get("pos") {
        Some(p) => vec3(ctx, &format!("{what} pos"), p)?,
        None => Vector3::zeros(),
    };
    let (rot, diag) = match (a.get("diaginertia"), a.get("fullinertia")) {
        (Some(d), None) => (
            ctx.orientation(&what, a)?,
            vec3(ctx, &format!("{what} diaginertia"), d)?,
        ),
        (None, Some(f)) => {
            // Six values ixx iyy izz ixy ixz iyz in the body frame: diagonalise.
            let v = floats(ctx, &format!("{what} fullinertia"), f, 6)?;
            let m = Matrix3::new(v[0], v[3], v[4], v[3], v[1], v[5], v[4], v[5], v[2]);
            let e = m.symmetric_eigen();
            let mut r = e.eigenvectors;
            if r.determinant() < 0.0 {
                r.column_mut(2).neg_mut();
            }
            (
                UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
                e.eigenvalues,
            )
        }
        _ => {
            return Err(err(
                ctx.path,
                format!("{what}: give exactly one of diaginertia and fullinertia"),
            ))
        }
    };
    if diag.iter().any(|&d| !(d >= 0.0)) {
        return Err(err(
            ctx.path,
            format!("{what}: inertia must be non-negative"),
        ));
    }
    Ok(Inertial {
        mass,
        pos,
        rot,
        diag,
    })
}

fn read_geom(ctx: &Ctx, what: &str, a: &Attrs) -> Result<Geom> {
    let kind = a.get("type").map(String::as_str).unwrap_or("sphere");
    let size: Vec<f64> = match a.get("size") {
        Some(s) => s
            .split_whitespace()
            .map(str::parse::<f64>)
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| err(ctx.path, format!("{what}: size=\"{s}\" is not numbers")))?,
        None => Vec::new(),
    };
    if size.iter().any(|&v| !(v > 0.0) || !v.is_finite()) {
        return Err(err(ctx.path, format!("{what}: sizes must be positive")));
    }
    let need = |n: usize| -> Result<()> {
        if size.len() < n {
            return Err(err(
                ctx.path,
                format!("{what}: a {kind} needs {n} size values, got {}", size.len()),
            ));
        }
        Ok(())
    };
    let (mut pos, mut rot) = (
        match a.get("pos") {
            Some(p) => vec3(ctx, &format!("{what} pos"), p)?,
            None => Vector3::zeros(),
        },
        ctx.orientation(what, a)?,
    );
    let mut half_length = size.get(1).copied();
    if let Some(ft) = a.get("fromto") {
        if !matches!(kind, "capsule" | "cylinder") {
            return Err(err(
                ctx.path,
                format!("{what}: fromto is only read for capsules and cylinders"),
            ));
        }
        let v = floats(ctx, &format!("{what} fromto"), ft, 6)?;
        let (p0, p1) = (
            Vector3::new(v[0], v[1], v[2]),
            Vector3::new(v[3], v[4], v[5]),
        );
        let d = p1 - p0;
        if d.norm() == 0.0 {
            return Err(err(ctx.path, format!("{what}: fromto has zero length")));
        }
        pos = (p0 + p1) / 2.0;
        rot =
            UnitQuaternion::rotation_between(&Vector3::z(), &d.normalize()).unwrap_or_else(|| {
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
            });
        half_length = Some(d.norm() / 2.0);
    }
    let shape = match kind {
        "sphere" => {
            need(1)?;
            GeomShape::Sphere { radius: size[0] }
        }
        "capsule" | "cylinder" => {
            need(1)?;
            let Some(h) = half_length else {
                return Err(err(
                    ctx.path,
                    format!("{what}: a {kind} needs a half-length or fromto"),
                ));
            };
            if kind == "capsule" {
                GeomShape::Capsule {
                    radius: size[0],
                    half_length: h,
                }
            } else {
                GeomShape::Cylinder {
                    radius: size[0],
                    half_length: h,
                }
            }
        }
        "box" => {
            need(3)?;
            GeomShape::Box {
                half: Vector3::new(size[0], size[1], size[2]),
            }
        }
        other => GeomShape::Unsupported(other.to_string()),
    };
    let friction = match a.get("friction") {
        Some(f) => {
            let v: Vec<f64> = f
                .split_whitespace()
                .filter_map(|x| x.parse().ok())
                .collect();
            match v.first() {
                Some(&mu) if mu >= 0.0 && mu.is_finite() => mu,
                _ => {
                    return Err(err(
                        ctx.path,
                        format!("{what}: friction=\"{f}\" is not a non-negative number"),
                    ))
                }
            }
        }
        None => 1.0,
    };
    let int = |key: &str| -> Result<u32> {
        match a.get(key) {
            None => Ok(1),
            Some(s) => s.parse::<u32>().map_err(|_| {
                err(
                    ctx.path,
                    format!("{what}: {key}=\"{s}\" is not a non-negative integer"),
                )
            }),
        }
    };
    Ok(Geom {
        shape,
        pos,
        rot,
        friction,
        contype: int("contype")?,
        conaffinity: int("conaffinity")?,
        density: scalar(ctx, a, what, "density", 1000.0)?,
    })
}

fn read_body(
    ctx: &Ctx,
    node: roxmltree::Node,
    parent: Option<usize>,
    childclass: &str,
    model: &mut Model,
) -> Result<()> {
    let a = attrs(node);
    let name = a
        .get("name")
        .cloned()
        .unwrap_or_else(|| format!("body{}", model.bodies.len()));
    let pos = match a.get("pos") {
        Some(p) => vec3(ctx, &format!("body {name} pos"), p)?,
        None => Vector3::zeros(),
    };
    let rot = ctx.orientation(&format!("body {name}"), &a)?;
    let childclass = a
        .get("childclass")
        .map(String::as_str)
        .unwrap_or(childclass);
    let index = model.bodies.len();
    model.bodies.push(Body {
        name: name.clone(),
        parent,
        pos,
        rot,
        joints: Vec::new(),
        inertial: None,
        geoms: Vec::new(),
    });
    for child in node.children().filter(|c| c.is_element()) {
        let tag = child.tag_name().name();
        match tag {
            "joint" | "freejoint" => {
                let own = attrs(child);
                let class = own
                    .get("class")
                    .cloned()
                    .unwrap_or_else(|| childclass.to_string());
                let j = if tag == "freejoint" {
                    own
                } else {
                    ctx.resolve("joint", &class, own)?
                };
                let kind = if tag == "freejoint" {
                    "free"
                } else {
                    j.get("type").map(String::as_str).unwrap_or("hinge")
                };
                let jname = j
                    .get("name")
                    .cloned()
                    .unwrap_or_else(|| format!("joint{}", model.joints.len()));
                match kind {
                    "free" if parent.is_none() => continue,
                    "hinge" | "slide" => {}
                    other => {
                        return Err(err(ctx.path, format!("joint {jname}: type \"{other}\" is not supported (hinge and slide are; a free joint only on a root body)")));
                    }
                }
                let axis = match j.get("axis") {
                    Some(s) => vec3(ctx, &format!("joint {jname} axis"), s)?,
                    None => Vector3::z(),
                };
                if axis.norm() == 0.0 {
                    return Err(err(ctx.path, format!("joint {jname}: axis is zero")));
                }
                let anchor = match j.get("pos") {
                    Some(s) => vec3(ctx, &format!("joint {jname} pos"), s)?,
                    None => Vector3::zeros(),
                };
                if let Some(r) = j.get("ref") {
                    if floats(ctx, &format!("joint {jname} ref"), r, 1)?[0] != 0.0 {
                        return Err(err(
                            ctx.path,
                            format!("joint {jname}: a non-zero ref is not supported"),
                        ));
                    }
                }
                let limited = match j.get("limited").map(String::as_str) {
                    Some("true") => true,
                    Some("false") => false,
                    _ if !ctx.autolimits && j.contains_key("range") => {
                        return Err(err(ctx.path, format!("joint {jname}: a range without limited=\"true\" while autolimits is false")));
                    }
                    _ => j.contains_key("range"),
                };
                let range = match (limited, j.get("range")) {
                    (true, Some(s)) => {
                        let r = floats(ctx, &format!("joint {jname} range"), s, 2)?;
                        let (lo, hi) = if kind == "hinge" {
                            (ctx.angle(r[0]), ctx.angle(r[1]))
                        } else {
                            (r[0], r[1])
                        };
                        if lo > hi {
                            return Err(err(
                                ctx.path,
                                format!(
                                    "joint {jname}: range lower bound {} above upper {}",
                                    r[0], r[1]
                                ),
                            ));
                        }
                        Some((lo, hi))
                    }
                    (true, None) => {
                        return Err(err(
                            ctx.path,
                            format!("joint {jname}: limited without a range"),
                        ))
                    }
                    _ => None,
                };
                model.bodies[index].joints.push(model.joints.len());
                let jwhat = format!("joint {jname}");
                model.joints.push(Joint {
                    name: jname,
                    body: index,
                    kind: if kind == "hinge" {
                        JointKind::Hinge
                    } else {
                        JointKind::Slide
                    },
                    axis: axis.normalize(),
                    anchor,
                    range,
                    damping: scalar(ctx, &j, &jwhat, "damping", 0.0)?,
                    armature: scalar(ctx, &j, &jwhat, "armature", 0.0)?,
                    frictionloss: scalar(ctx, &j, &jwhat, "frictionloss", 0.0)?,
                });
            }
            "site" => {
                let own = attrs(child);
                let class = own
                    .get("class")
                    .cloned()
                    .unwrap_or_else(|| childclass.to_string());
                let s = ctx.resolve("site", &class, own)?;
                let sname = s
                    .get("name")
                    .cloned()
                    .unwrap_or_else(|| format!("site{}", model.sites.len()));
                if s.contains_key("fromto") {
                    return Err(err(
                        ctx.path,
                        format!(
                            "site {sname}: fromto is not supported; give pos and an orientation"
                        ),
                    ));
                }
                let pos = match s.get("pos") {
                    Some(p) => vec3(ctx, &format!("site {sname} pos"), p)?,
                    None => Vector3::zeros(),
                };
                let rot = ctx.orientation(&format!("site {sname}"), &s)?;
                model.sites.push(Site {
                    name: sname,
                    body: index,
                    pos,
                    rot,
                });
            }
            "inertial" => {
                let a = ctx.resolve("inertial", childclass, attrs(child))?;
                model.bodies[index].inertial = Some(read_inertial(ctx, &name, &a)?);
            }
            "geom" => {
                let own = attrs(child);
                let class = own
                    .get("class")
                    .cloned()
                    .unwrap_or_else(|| childclass.to_string());
                let g = ctx.resolve("geom", &class, own)?;
                let what = format!("body {name} geom {}", model.bodies[index].geoms.len());
                model.bodies[index].geoms.push(read_geom(ctx, &what, &g)?);
            }
            "body" => read_body(ctx, child, Some(index), childclass, model)?,
            "frame" | "replicate" | "attach" | "include" => {
                return Err(err(
                    ctx.path,
                    format!("<{tag}> inside body {name} is not supported"),
                ));
            }
            _ => {}
        }
    }
    Ok(())
}

/// Fixed tendons, position actuators and contact exclusions, which refer to joints and bodies
/// by name. Other actuator kinds (motor, velocity, general) are not servos and are skipped.
fn read_actuation(ctx: &Ctx, root: roxmltree::Node, model: &mut Model) -> Result<()> {
    let joint = |name: &str, what: &str| -> Result<usize> {
        model
            .joints
            .iter()
            .position(|j| j.name == name)
            .ok_or_else(|| err(ctx.path, format!("{what}: no joint named \"{name}\"")))
    };
    let body = |name: &str, what: &str| -> Result<usize> {
        model
            .bodies
            .iter()
            .position(|b| b.name == name)
            .ok_or_else(|| err(ctx.path, format!("{what}: no body named \"{name}\"")))
    };
    let sections = |tag: &'static str| {
        root.children()
            .filter(move |c| c.is_element() && c.tag_name().name() == tag)
            .flat_map(|c| c.children().filter(|e| e.is_element()))
    };
    let mut tendons: HashMap<String, Vec<(usize, f64)>> = HashMap::new();
    for t in sections("tendon") {
        let name = t.attribute("name").unwrap_or("").to_string();
        if t.tag_name().name() != "fixed" {
            continue;
        }
        let what = format!("tendon {name}");
        let mut parts = Vec::new();
        for j in t
            .children()
            .filter(|c| c.is_element() && c.tag_name().name() == "joint")
        {
            let jn = j.attribute("joint").unwrap_or("");
            let coef = match j.attribute("coef") {
                Some(c) => floats(ctx, &format!("{what} coef"), c, 1)?[0],
                None => 1.0,
            };
            parts.push((joint(jn, &what)?, coef));
        }
        if parts.is_empty() || parts.iter().all(|p| p.1 == 0.0) {
            return Err(err(
                ctx.path,
                format!("{what}: no joints with a non-zero coef"),
            ));
        }
        tendons.insert(name, parts);
    }
    let mut actuators = Vec::new();
    for a in sections("actuator") {
        if a.tag_name().name() != "position" {
            continue;
        }
        let own = attrs(a);
        let class = own.get("class").cloned().unwrap_or_else(|| "main".into());
        let at = ctx.resolve("position", &class, own)?;
        let name = at
            .get("name")
            .cloned()
            .unwrap_or_else(|| format!("actuator{}", actuators.len()));
        let what = format!("actuator {name}");
        let transmission = match (at.get("joint"), at.get("tendon")) {
            (Some(j), None) => vec![(joint(j, &what)?, 1.0)],
            (None, Some(t)) => tendons
                .get(t)
                .cloned()
                .ok_or_else(|| err(ctx.path, format!("{what}: no fixed tendon named \"{t}\"")))?,
            _ => {
                return Err(err(
                    ctx.path,
                    format!("{what}: give exactly one of joint and tendon"),
                ))
            }
        };
        let forcerange = match at.get("forcerange") {
            Some(f) if at.get("forcelimited").map(String::as_str) != Some("false") => {
                let v = floats(ctx, &format!("{what} forcerange"), f, 2)?;
                if v[0] > v[1] {
                    return Err(err(ctx.path, format!("{what}: forcerange is reversed")));
                }
                Some((v[0], v[1]))
            }
            _ => None,
        };
        actuators.push(Actuator {
            name: name.clone(),
            transmission,
            kp: scalar(ctx, &at, &what, "kp", 1.0)?,
            kv: scalar(ctx, &at, &what, "kv", 0.0)?,
            dampratio: match at.get("dampratio") {
                Some(_) => Some(scalar(ctx, &at, &what, "dampratio", 0.0)?),
                None => None,
            },
            forcerange,
        });
    }
    let mut excludes = Vec::new();
    for e in sections("contact") {
        if e.tag_name().name() == "exclude" {
            let (b1, b2) = (
                e.attribute("body1").unwrap_or(""),
                e.attribute("body2").unwrap_or(""),
            );
            excludes.push((body(b1, "contact exclude")?, body(b2, "contact exclude")?));
        }
    }
    model.actuators = actuators;
    model.excludes = excludes;
    Ok(())
}

/// Reads an MJCF document (`path` names it in errors).
pub fn parse(text: &str, path: &str) -> Result<Model> {
    let doc =
        roxmltree::Document::parse(text).map_err(|e| err(path, format!("not valid XML: {e}")))?;
    let root = doc.root_element();
    if root.tag_name().name() != "mujoco" {
        return Err(err(
            path,
            format!(
                "the root element is <{}>, not <mujoco>",
                root.tag_name().name()
            ),
        ));
    }
    let mut ctx = Ctx {
        path,
        degrees: true,
        autolimits: true,
        eulerseq: vec!['x', 'y', 'z'],
        classes: HashMap::new(),
    };
    ctx.classes.insert("main".into(), (None, HashMap::new()));
    for node in root.children().filter(|c| c.is_element()) {
        match node.tag_name().name() {
            "compiler" => {
                if let Some(a) = node.attribute("angle") {
                    ctx.degrees = match a {
                        "degree" => true,
                        "radian" => false,
                        other => {
                            return Err(err(
                                path,
                                format!("compiler angle=\"{other}\" is neither degree nor radian"),
                            ))
                        }
                    };
                }
                if let Some(a) = node.attribute("autolimits") {
                    ctx.autolimits = a == "true";
                }
                if let Some(s) = node.attribute("eulerseq") {
                    if s.len() != 3 || !s.chars().all(|c| "xyzXYZ".contains(c)) {
                        return Err(err(
                            path,
                            format!("compiler eulerseq=\"{s}\" is not three of xyzXYZ"),
                        ));
                    }
                    ctx.eulerseq = s.chars().collect();
                }
            }
            "default" => read_defaults(&mut ctx, node, None)?,
            "include" => {
                return Err(err(
                    path,
                    "<include> is not supported; inline the included file",
                ))
            }
            _ => {}
        }
    }
    let mut model = Model::default();
    let world = root
        .children()
        .find(|c| c.is_element() && c.tag_name().name() == "worldbody")
        .ok_or_else(|| err(path, "no <worldbody>"))?;
    for node in world.children().filter(|c| c.is_element()) {
        match node.tag_name().name() {
            "body" => read_body(&ctx, node, None, "main", &mut model)?,
            "frame" | "replicate" | "attach" => {
                return Err(err(
                    path,
                    format!(
                        "<{}> in <worldbody> is not supported",
                        node.tag_name().name()
                    ),
                ));
            }
            _ => {}
        }
    }
    if model.bodies.is_empty() {
        return Err(err(path, "<worldbody> has no bodies"));
    }
    read_actuation(&ctx, root, &mut model)?;
    model.finish();
    Ok(model)
}

/// Reads an MJCF file.
pub fn load(path: &std::path::Path) -> Result<Model> {
    let name = path.display().to_string();
    let text =
        std::fs::read_to_string(path).map_err(|e| err(&name, format!("cannot read: {e}")))?;
    parse(&text, &name)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ARM: &str = r#"<mujoco>
      <default>
        <geom friction="0.7"/>
        <default class="soft"><geom contype="0" conaffinity="0"/><position kp="3"/></default>
      </default>
      <worldbody>
        <body name="base">
          <body name="link" pos="0 0 0.1">
            <inertial pos="0 0 0.05" mass="2" fullinertia="2 3 4 0 0 0"/>
            <joint name="a" axis="0 1 0" range="-1 1" damping="0.5" armature="0.01" frictionloss="0.2"/>
            <geom type="capsule" size="0.02" fromto="0 0 0 0 0 0.2"/>
            <geom class="soft" type="mesh" mesh="m"/>
            <body name="tip" pos="0 0 0.2">
              <joint name="b" axis="1 0 0"/>
              <geom type="box" size="0.01 0.02 0.03" friction="4 0.01 0.001"/>
            </body>
          </body>
        </body>
      </worldbody>
      <tendon><fixed name="t"><joint joint="a" coef="1"/><joint joint="b" coef="2"/></fixed></tendon>
      <actuator>
        <position name="pa" joint="a" kp="50" dampratio="1" forcerange="-5 5"/>
        <position name="pt" class="soft" tendon="t"/>
        <motor name="m" joint="b"/>
      </actuator>
      <contact><exclude body1="base" body2="tip"/></contact>
    </mujoco>"#;

    #[test]
    fn dynamics_geoms_and_actuators_are_read() {
        let m = parse(ARM, "arm.xml").unwrap();
        let link = &m.bodies[1];
        let i = link.inertial.unwrap();
        assert_eq!(i.mass, 2.0);
        let mut d: Vec<f64> = i.diag.iter().copied().collect();
        d.sort_by(f64::total_cmp);
        assert!((d[0] - 2.0).abs() < 1e-12 && (d[2] - 4.0).abs() < 1e-12);
        match link.geoms[0].shape {
            GeomShape::Capsule {
                radius,
                half_length,
            } => assert!((radius - 0.02).abs() < 1e-15 && (half_length - 0.1).abs() < 1e-15),
            ref s => panic!("{s:?}"),
        }
        assert!((link.geoms[0].pos - Vector3::new(0.0, 0.0, 0.1)).norm() < 1e-15);
        assert_eq!(link.geoms[0].friction, 0.7);
        assert_eq!(link.geoms[1].shape, GeomShape::Unsupported("mesh".into()));
        assert_eq!((link.geoms[1].contype, link.geoms[1].conaffinity), (0, 0));
        assert_eq!(m.bodies[2].geoms[0].friction, 4.0);
        let a = &m.joints[0];
        assert_eq!((a.damping, a.armature, a.frictionloss), (0.5, 0.01, 0.2));
        assert_eq!(m.actuators.len(), 2, "the motor is not a servo");
        assert_eq!(m.actuators[0].dampratio, Some(1.0));
        assert_eq!(m.actuators[0].forcerange, Some((-5.0, 5.0)));
        assert_eq!(m.actuators[1].transmission, vec![(0, 1.0), (1, 2.0)]);
        assert_eq!(m.actuators[1].kp, 3.0);
        assert_eq!(m.excludes, vec![(0, 2)]);
    }

    #[test]
    fn bad_actuation_is_named() {
        for (bad, says) in [
            (r#"tendon="nope""#, "no fixed tendon"),
            (r#"joint="zz""#, "no joint named"),
            (r#"joint="a" tendon="t""#, "exactly one"),
            (r#"joint="a" kp="-1""#, "negative"),
        ] {
            let text = ARM.replace(r#"tendon="t"/>"#, &format!("{bad}/>"));
            let e = parse(&text, "arm.xml").unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("actuator pt"), "{e}");
        }
        let text = ARM.replace(r#"fullinertia="2 3 4 0 0 0""#, "");
        let e = parse(&text, "arm.xml").unwrap_err().to_string();
        assert!(e.contains("diaginertia"), "{e}");
    }
}
