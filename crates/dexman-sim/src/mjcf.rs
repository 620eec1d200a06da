//! Reading the kinematic part of an MJCF file: the body tree, hinge and slide joints (axis,
//! anchor, range) and sites, with `<default>` classes, `childclass`, `<compiler angle eulerseq>`
//! and every MJCF orientation form (`quat`, `axisangle`, `euler`, `xyaxes`, `zaxis`).
//!
//! Geometry, inertia, actuators and tendons are left to the simulator. A free joint on a root
//! body is read as "the base is placed by the scene" and dropped; ball joints, `<include>`,
//! `<frame>`, `<replicate>` and `<attach>` are refused with a message naming the element.

use crate::error::{Result, SimError};
use crate::kinematics::{Body, Joint, JointKind, Model, Site};
use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector3};
use std::collections::HashMap;

type Attrs = HashMap<String, String>;

struct Ctx<'a> {
    path: &'a str,
    degrees: bool,
    autolimits: bool,
    eulerseq: Vec<char>,
    /// Class name → (parent class, joint defaults, site defaults).
    classes: HashMap<String, (Option<String>, Attrs, Attrs)>,
}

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

    /// The attributes of `kind` ("joint" or "site") from class `class` and its ancestors,
    /// overridden by the element's own.
    fn resolve(&self, kind: &str, class: &str, own: Attrs) -> Result<Attrs> {
        let mut chain = Vec::new();
        let mut c = Some(class.to_string());
        while let Some(name) = c {
            let Some((parent, joint, site)) = self.classes.get(&name) else {
                return Err(err(self.path, format!("class \"{name}\" is not defined")));
            };
            chain.push(if kind == "joint" { joint } else { site });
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
    let mut joint = Attrs::new();
    let mut site = Attrs::new();
    for child in node.children().filter(|c| c.is_element()) {
        match child.tag_name().name() {
            "joint" => joint = attrs(child),
            "site" => site = attrs(child),
            _ => {}
        }
    }
    ctx.classes.insert(name.clone(), (parent, joint, site));
    for child in node
        .children()
        .filter(|c| c.is_element() && c.tag_name().name() == "default")
    {
        read_defaults(ctx, child, Some(name.clone()))?;
    }
    Ok(())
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
    ctx.classes
        .insert("main".into(), (None, Attrs::new(), Attrs::new()));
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
