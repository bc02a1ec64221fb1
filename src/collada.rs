//! COLLADA (`.dae`) meshes, which MuJoCo cannot read, turned into the vertex and face lists
//! an MJCF `<mesh>` can hold inline.
//!
//! ROS robots ship many of their meshes as COLLADA (example-robot-data's HyQ, Baxter and
//! Tiago among them). What is read is what collides and what is drawn: the triangles of
//! every geometry the file's visual scene instances (`<triangles>`, `<polylist>`,
//! `<polygons>`, `<trifans>`, `<tristrips>`; polygons split into fans), placed by the
//! transforms of the nodes above it and scaled by the file's `<unit meter>`. A file with no
//! visual scene gives all its geometries as they stand. `<up_axis>` is ignored, as RViz and
//! MoveIt ignore it: ROS meshes are drawn in the link's frame whatever the tag says, and about
//! a third of example-robot-data's `.dae` files say `Y_UP`.
//!
//! Written on `roxmltree` rather than taken from a COLLADA crate: `mesh-loader` composes a
//! node's transform with its parents' in reverse order (a node's offset ignores the file's
//! unit), and `dae-parser` refuses 85 of the 298 `.dae` files in example-robot-data and
//! pybullet_data for a missing `<created>` date.

use std::collections::HashMap;

use nalgebra::{Matrix4, Point3, Unit, Vector3};
use roxmltree::Node;

use crate::mesh::{MeshBuilder, TriangleMesh};

/// Deepest nesting of nodes followed, which also stops a node that instances itself.
const MAX_DEPTH: usize = 64;

/// Most nodes visited: nodes that instance a node twice, nested, would multiply without end.
const MAX_NODES: usize = 100_000;

/// Reads the triangles of a COLLADA file; the error says what is wrong with it.
pub fn read(bytes: &[u8]) -> Result<TriangleMesh, String> {
    let text = std::str::from_utf8(bytes).map_err(|_| "not valid COLLADA: not UTF-8 text")?;
    let options = roxmltree::ParsingOptions {
        allow_dtd: true,
        ..Default::default()
    };
    let doc = roxmltree::Document::parse_with_options(text.trim_start_matches('\u{feff}'), options)
        .map_err(|e| format!("not valid COLLADA: {e}"))?;
    let root = doc.root_element();
    if root.tag_name().name() != "COLLADA" {
        return Err(format!(
            "not valid COLLADA: the root element is <{}>",
            root.tag_name().name()
        ));
    }
    let unit = match child(root, "asset").and_then(|a| child(a, "unit")) {
        Some(u) => match u.attribute("meter").map(str::trim) {
            None => 1.0,
            Some(v) => match v.parse::<f64>() {
                Ok(m) if m.is_finite() && m > 0.0 => m,
                _ => return Err(format!("<unit meter=\"{v}\">, expected a number > 0")),
            },
        },
        None => 1.0,
    };
    let mut reader = Reader {
        by_id: doc
            .descendants()
            .filter_map(|n| Some((n.attribute("id")?, n)))
            .collect(),
        positions: HashMap::new(),
        mesh: MeshBuilder::default(),
        visited: 0,
    };
    let top = Matrix4::new_nonuniform_scaling(&Vector3::repeat(unit));
    let scene = child(root, "scene")
        .and_then(|s| child(s, "instance_visual_scene"))
        .map(|i| reader.target(i));
    match scene {
        Some(scene) => reader.node(scene?, &top, 0)?,
        None => {
            let geometries = elements(root)
                .filter(|n| n.has_tag_name("library_geometries"))
                .flat_map(elements)
                .filter(|n| n.has_tag_name("geometry"));
            for g in geometries {
                reader.geometry(g, &top)?;
            }
        }
    }
    reader.mesh.finish()
}

fn elements<'a, 'i>(n: Node<'a, 'i>) -> impl Iterator<Item = Node<'a, 'i>> {
    n.children().filter(Node::is_element)
}

fn child<'a, 'i>(n: Node<'a, 'i>, name: &str) -> Option<Node<'a, 'i>> {
    elements(n).find(|c| c.has_tag_name(name))
}

/// The whitespace-separated numbers of an element's text.
fn numbers<T: std::str::FromStr>(n: Node) -> Result<Vec<T>, String> {
    n.text()
        .unwrap_or("")
        .split_ascii_whitespace()
        .map(|w| {
            w.parse()
                .map_err(|_| format!("<{}>: '{w}' is not a number", n.tag_name().name()))
        })
        .collect()
}

/// `count` finite numbers from an element's text.
fn finite<const N: usize>(n: Node) -> Result<[f64; N], String> {
    let v: Vec<f64> = numbers(n)?;
    match <[f64; N]>::try_from(v) {
        Ok(a) if a.iter().all(|x| x.is_finite()) => Ok(a),
        _ => Err(format!(
            "<{}>: expected {N} finite numbers",
            n.tag_name().name()
        )),
    }
}

struct Reader<'a, 'i> {
    by_id: HashMap<&'a str, Node<'a, 'i>>,
    /// The points of each `<source>` read so far, by id.
    positions: HashMap<&'a str, std::rc::Rc<Vec<Point3<f64>>>>,
    mesh: MeshBuilder,
    /// Nodes visited so far.
    visited: usize,
}

impl<'a, 'i> Reader<'a, 'i> {
    /// The element a `url="#id"` (or `source="#id"`) attribute names.
    fn target(&self, n: Node<'a, 'i>) -> Result<Node<'a, 'i>, String> {
        let name = n.tag_name().name();
        let url = n
            .attribute("url")
            .or_else(|| n.attribute("source"))
            .ok_or_else(|| format!("<{name}> names nothing"))?;
        url.strip_prefix('#')
            .and_then(|id| self.by_id.get(id).copied())
            .ok_or_else(|| format!("<{name}> names '{url}', which is not in the file"))
    }

    /// A node (or visual scene) and everything below it, placed by `parent` and the node's
    /// own transforms, which apply in the order written.
    fn node(&mut self, n: Node<'a, 'i>, parent: &Matrix4<f64>, depth: usize) -> Result<(), String> {
        if depth > MAX_DEPTH {
            return Err(format!(
                "nodes nest more than {MAX_DEPTH} deep (does a node instance itself?)"
            ));
        }
        self.visited += 1;
        if self.visited > MAX_NODES {
            return Err(format!("the scene instances more than {MAX_NODES} nodes"));
        }
        let mut at = *parent;
        for t in elements(n) {
            at *= match t.tag_name().name() {
                "matrix" => Matrix4::from_row_slice(&finite::<16>(t)?),
                "translate" => Matrix4::new_translation(&Vector3::from(finite::<3>(t)?)),
                "scale" => Matrix4::new_nonuniform_scaling(&Vector3::from(finite::<3>(t)?)),
                "rotate" => {
                    let [x, y, z, degrees] = finite::<4>(t)?;
                    match Unit::try_new(Vector3::new(x, y, z), 1e-12) {
                        Some(axis) => Matrix4::from_axis_angle(&axis, degrees.to_radians()),
                        None => Matrix4::identity(),
                    }
                }
                other @ ("lookat" | "skew") => {
                    return Err(format!("<{other}> transforms are not supported"))
                }
                _ => continue,
            };
        }
        for c in elements(n) {
            match c.tag_name().name() {
                "instance_geometry" => {
                    let g = self.target(c)?;
                    self.geometry(g, &at)?;
                }
                "node" => self.node(c, &at, depth + 1)?,
                "instance_node" => {
                    let target = self.target(c)?;
                    self.node(target, &at, depth + 1)?;
                }
                _ => {}
            }
        }
        Ok(())
    }

    /// Adds a geometry's triangles, placed by `at`.
    fn geometry(&mut self, g: Node<'a, 'i>, at: &Matrix4<f64>) -> Result<(), String> {
        // Curves and convex hulls given as such carry no triangles to read.
        let Some(mesh) = child(g, "mesh") else {
            return Ok(());
        };
        // A mirroring transform turns the faces inside out; MuJoCo wants them outwards.
        let mirrored = at.fixed_view::<3, 3>(0, 0).determinant() < 0.0;
        for prim in elements(mesh) {
            let kind = prim.tag_name().name();
            if !["triangles", "polylist", "polygons", "trifans", "tristrips"].contains(&kind) {
                continue;
            }
            let inputs: Vec<Node> = elements(prim).filter(|i| i.has_tag_name("input")).collect();
            let offset = |i: &Node| i.attribute("offset").and_then(|o| o.parse::<usize>().ok());
            let stride = inputs
                .iter()
                .filter_map(offset)
                .max()
                .map_or(1, |m| m.saturating_add(1));
            let Some(vertex) = inputs
                .iter()
                .find(|i| i.attribute("semantic") == Some("VERTEX"))
            else {
                return Err(format!("<{kind}> has no VERTEX input"));
            };
            let at_offset = offset(vertex).unwrap_or(0);
            let points = self.vertex_points(self.target(*vertex)?)?;
            let mut corners = |p: Node| -> Result<Vec<u32>, String> {
                let raw: Vec<usize> = numbers(p)?;
                raw.iter()
                    .skip(at_offset)
                    .step_by(stride)
                    .map(|&k| {
                        let q = points.get(k).ok_or_else(|| {
                            format!("<{kind}> names vertex {k} of {}", points.len())
                        })?;
                        self.vertex(at.transform_point(q))
                    })
                    .collect()
            };
            let mut polygons: Vec<Vec<u32>> = Vec::new();
            let lists = elements(prim).filter(|p| p.has_tag_name("p"));
            match kind {
                "triangles" => {
                    for p in lists {
                        polygons.extend(corners(p)?.chunks_exact(3).map(<[u32]>::to_vec));
                    }
                }
                "polylist" => {
                    let counts: Vec<usize> =
                        child(prim, "vcount").map_or(Ok(Vec::new()), numbers)?;
                    let all = match elements(prim).find(|p| p.has_tag_name("p")) {
                        Some(p) => corners(p)?,
                        None => Vec::new(),
                    };
                    let mut rest = all.as_slice();
                    for n in counts {
                        let (one, more) = rest.split_at_checked(n).ok_or_else(|| {
                            "<polylist>: <vcount> counts more corners than <p> holds".to_string()
                        })?;
                        polygons.push(one.to_vec());
                        rest = more;
                    }
                }
                "polygons" => {
                    // A polygon with holes (`<ph>`) keeps its outline, the holes filled.
                    let outlines = elements(prim).filter_map(|p| match p.tag_name().name() {
                        "p" => Some(p),
                        "ph" => child(p, "p"),
                        _ => None,
                    });
                    for p in outlines {
                        polygons.push(corners(p)?);
                    }
                }
                "trifans" => {
                    for p in lists {
                        polygons.push(corners(p)?);
                    }
                }
                _ => {
                    for p in lists {
                        let strip = corners(p)?;
                        for (k, t) in strip.windows(3).enumerate() {
                            // Every second triangle of a strip runs the other way round.
                            polygons.push(if k % 2 == 0 {
                                t.to_vec()
                            } else {
                                vec![t[1], t[0], t[2]]
                            });
                        }
                    }
                }
            }
            for poly in &polygons {
                for k in 1..poly.len().saturating_sub(1) {
                    let [a, b, c] = [poly[0], poly[k], poly[k + 1]];
                    self.mesh
                        .triangle(if mirrored { [a, c, b] } else { [a, b, c] });
                }
            }
        }
        Ok(())
    }

    /// The points of a `<vertices>` element's POSITION input.
    fn vertex_points(
        &mut self,
        vertices: Node<'a, 'i>,
    ) -> Result<std::rc::Rc<Vec<Point3<f64>>>, String> {
        let position = elements(vertices)
            .find(|i| i.has_tag_name("input") && i.attribute("semantic") == Some("POSITION"))
            .ok_or("<vertices> has no POSITION input")?;
        let source = self.target(position)?;
        let id = source.attribute("id").unwrap_or("");
        if let Some(p) = self.positions.get(id) {
            return Ok(p.clone());
        }
        let values: Vec<f64> = match child(source, "float_array") {
            Some(a) => numbers(a)?,
            None => return Err(format!("<source id=\"{id}\"> has no <float_array>")),
        };
        if let Some(x) = values.iter().find(|x| !x.is_finite()) {
            return Err(format!(
                "<source id=\"{id}\">: coordinate {x}, expected a finite number"
            ));
        }
        let accessor = child(source, "technique_common").and_then(|t| child(t, "accessor"));
        let attr = |name: &str, default: usize| {
            accessor
                .and_then(|a| a.attribute(name))
                .and_then(|v| v.parse().ok())
                .unwrap_or(default)
        };
        let (stride, start) = (attr("stride", 3).max(3), attr("offset", 0));
        let count = attr("count", values.len().saturating_sub(start) / stride);
        let points: Vec<Point3<f64>> = (0..count)
            .map_while(|k| {
                let at = k.checked_mul(stride)?.checked_add(start)?;
                values
                    .get(at..at.checked_add(3)?)
                    .map(|v| Point3::new(v[0], v[1], v[2]))
            })
            .collect();
        let points = std::rc::Rc::new(points);
        self.positions.insert(id, points.clone());
        Ok(points)
    }

    /// The index of a vertex in the mesh, added if it is new; an error if a transform took
    /// it out of `f32`'s range.
    fn vertex(&mut self, p: Point3<f64>) -> Result<u32, String> {
        self.mesh
            .vertex([p.x, p.y, p.z])
            .map_err(|x| format!("a vertex is placed at coordinate {x} by its node transforms"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tetrahedron in millimetres in a node that turns it 90° about z, then moves it
    /// 100 mm up.
    const TETRA: &str = include_str!("../tests/data/tetra_mm.dae");

    #[test]
    fn a_file_is_read_in_metres_in_its_node_frame_with_shared_corners_once() {
        // One more triangle on corners the others use, and one with a repeated corner.
        let more = TETRA
            .replace("<triangles count=\"4\">", "<triangles count=\"6\">")
            .replace("1 2 3</p>", "1 2 3 1 2 3 1 1 2</p>");
        let m = read(more.as_bytes()).unwrap();
        assert_eq!(
            m.faces,
            vec![[0, 1, 2], [0, 2, 3], [0, 3, 1], [2, 1, 3], [2, 1, 3]]
        );
        // In the order the faces first use them; (x, y, z) mm -> (-y, x, z + 100) mm -> m.
        let want = [
            [0.0, 0.0, 0.1],
            [-0.1, 0.0, 0.1],
            [0.0, 0.1, 0.1],
            [0.0, 0.0, 0.2],
        ];
        let close = |a: &[f32; 3], b: [f32; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
        assert_eq!(m.vertices.len(), 4);
        for (got, want) in m.vertices.iter().zip(want) {
            assert!(close(got, want), "{got:?} != {want:?}");
        }
    }

    #[test]
    fn a_broken_file_is_an_error_not_a_panic() {
        let bad_index = TETRA.replace("1 2 3</p>", "1 2 9</p>");
        assert_eq!(
            read(bad_index.as_bytes()).unwrap_err(),
            "<triangles> names vertex 9 of 4"
        );
        assert_eq!(
            read(b"<robot/>").unwrap_err(),
            "not valid COLLADA: the root element is <robot>"
        );
        assert!(read(b"<COLLADA>")
            .unwrap_err()
            .starts_with("not valid COLLADA: "));
        let no_faces = TETRA
            .replace("<triangles count=\"4\">", "<triangles count=\"1\">")
            .replace("0 2 1 0 1 3 0 3 2 1 2 3", "1 1 2");
        assert_eq!(read(no_faces.as_bytes()).unwrap_err(), "holds no triangles");
    }

    #[test]
    fn a_node_that_instances_itself_or_flings_a_vertex_past_f32_is_refused() {
        let looped = TETRA.replace(
            "<instance_geometry url=\"#tetra\"/>",
            "<instance_geometry url=\"#tetra\"/><node id=\"loop\"><instance_node url=\"#loop\"/></node>",
        );
        let e = read(looped.as_bytes()).unwrap_err();
        assert_eq!(
            e,
            "nodes nest more than 64 deep (does a node instance itself?)"
        );
        let far = TETRA.replace(
            "<translate>0 0 100</translate>",
            "<translate>1e308 0 0</translate>",
        );
        let e = read(far.as_bytes()).unwrap_err();
        assert_eq!(
            e,
            "a vertex is placed at coordinate inf by its node transforms"
        );
    }
}
