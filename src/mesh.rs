//! Triangle meshes that gruppo reads itself, where MuJoCo's readers cannot, and writes into
//! an MJCF `<mesh>` as inline vertex and face lists: COLLADA files ([`crate::collada`]),
//! ASCII STL files, and binary STL files of more than 200,000 triangles (MuJoCo's STL reader
//! takes binary files of 1 to 200,000 triangles only; ROS packages ship ASCII ones, such as
//! example-robot-data's `simple_humanoid`, and camera models past the limit, such as
//! ManiSkill's RealSense D415 at 425,000).

use std::collections::HashMap;
use std::fmt::Write as _;

/// Most triangles MuJoCo's STL reader takes from one file.
pub const MUJOCO_STL_TRIANGLES: usize = 200_000;

/// A triangle mesh with each distinct vertex stored once.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TriangleMesh {
    /// Vertex positions, in the file's frame, in metres.
    pub vertices: Vec<[f32; 3]>,
    /// Triangles, as indices into `vertices`.
    pub faces: Vec<[u32; 3]>,
}

impl TriangleMesh {
    /// The `vertex` and `face` attributes of an MJCF `<mesh>` that holds this mesh.
    pub fn mjcf_attributes(&self) -> String {
        let mut s = String::with_capacity(24 * self.vertices.len() + 12 * self.faces.len());
        s.push_str("vertex=\"");
        for (k, &x) in self.vertices.iter().flatten().enumerate() {
            let gap = if k > 0 { " " } else { "" };
            // Plain decimals would spell out a rounding residue like 6e-18 in 24 digits.
            let _ = if x == 0.0 || (1e-3..1e7).contains(&x.abs()) {
                write!(s, "{gap}{x}")
            } else {
                write!(s, "{gap}{x:e}")
            };
        }
        s.push_str("\" face=\"");
        for (k, i) in self.faces.iter().flatten().enumerate() {
            let _ = write!(s, "{}{i}", if k > 0 { " " } else { "" });
        }
        s.push('"');
        s
    }
}

/// Builds a [`TriangleMesh`], storing each distinct vertex once.
#[derive(Debug, Default)]
pub struct MeshBuilder {
    mesh: TriangleMesh,
    /// Each vertex's index in `mesh`, by its coordinates' bits.
    index: HashMap<[u32; 3], u32>,
}

impl MeshBuilder {
    /// The index of a vertex, added if it is new; `Err` with the coordinate that is not a
    /// finite `f32`.
    pub fn vertex(&mut self, p: [f64; 3]) -> Result<u32, f32> {
        let v = p.map(|x| x as f32);
        if let Some(&x) = v.iter().find(|x| !x.is_finite()) {
            return Err(x);
        }
        // +0 and -0 are one point.
        let key = v.map(|x| (x + 0.0).to_bits());
        let next = self.mesh.vertices.len() as u32;
        let id = *self.index.entry(key).or_insert(next);
        if id == next {
            self.mesh.vertices.push(v);
        }
        Ok(id)
    }

    /// Adds a triangle; one with a repeated corner has no area, and no normal for MuJoCo,
    /// and is dropped.
    pub fn triangle(&mut self, [a, b, c]: [u32; 3]) {
        if a != b && b != c && a != c {
            self.mesh.faces.push([a, b, c]);
        }
    }

    /// The mesh, or an error if it holds no triangle.
    pub fn finish(self) -> Result<TriangleMesh, String> {
        if self.mesh.faces.is_empty() {
            return Err("holds no triangles".into());
        }
        Ok(self.mesh)
    }
}

/// The triangle count a binary STL file's header gives, if its size matches it.
fn binary_stl_triangles(bytes: &[u8]) -> Option<usize> {
    let n = u32::from_le_bytes(bytes.get(80..84)?.try_into().ok()?) as usize;
    (bytes.len() == 84 + 50 * n).then_some(n)
}

/// Whether MuJoCo's STL reader would refuse this STL file that gruppo can read: an ASCII
/// file, or a binary one of more than [`MUJOCO_STL_TRIANGLES`].
pub fn stl_beyond_mujoco(bytes: &[u8]) -> bool {
    match binary_stl_triangles(bytes) {
        Some(n) => n > MUJOCO_STL_TRIANGLES,
        None => bytes.trim_ascii_start().starts_with(b"solid"),
    }
}

/// Reads an STL file, binary or ASCII; the error says what is wrong with it.
pub fn read_stl(bytes: &[u8]) -> Result<TriangleMesh, String> {
    let mut mesh = MeshBuilder::default();
    let mut corner = |p: [f64; 3]| {
        mesh.vertex(p)
            .map_err(|x| format!("vertex coordinate {x}, expected a finite number"))
    };
    let mut corners: Vec<u32> = Vec::new();
    if let Some(n) = binary_stl_triangles(bytes) {
        for t in bytes[84..84 + 50 * n].chunks_exact(50) {
            // A normal, then three corners of three little-endian f32 each.
            for v in t[12..48].chunks_exact(12) {
                let f =
                    |i: usize| f64::from(f32::from_le_bytes([v[i], v[i + 1], v[i + 2], v[i + 3]]));
                corners.push(corner([f(0), f(4), f(8)])?);
            }
        }
    } else {
        let text = std::str::from_utf8(bytes).map_err(|_| {
            "not an STL file: neither binary (its size does not match its triangle count) nor text"
        })?;
        for (k, line) in text.lines().enumerate() {
            let mut words = line.split_ascii_whitespace();
            if words.next() != Some("vertex") {
                continue;
            }
            let xyz: Vec<f64> = words.map_while(|w| w.parse().ok()).collect();
            let [x, y, z] = xyz[..] else {
                return Err(format!("line {}: expected 'vertex X Y Z'", k + 1));
            };
            corners.push(corner([x, y, z])?);
        }
        if !corners.len().is_multiple_of(3) {
            return Err(format!(
                "its {} vertices do not make whole triangles",
                corners.len()
            ));
        }
    }
    for t in corners.chunks_exact(3) {
        mesh.triangle([t[0], t[1], t[2]]);
    }
    mesh.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    const TETRA_ASCII: &str = "solid tetra
facet normal 0 0 -1
  outer loop
    vertex 0 0 0
    vertex 0 1 0
    vertex 1 0 0
  endloop
endfacet
facet normal 0 -1 0
  outer loop
    vertex 0 0 0
    vertex 1 0 0
    vertex 0 0 1
  endloop
endfacet
facet normal -1 0 0
  outer loop
    vertex 0 0 0
    vertex 0 0 1
    vertex 0 1 0
  endloop
endfacet
facet normal 1 1 1
  outer loop
    vertex 1 0 0
    vertex 0 1 0
    vertex 0 0 1
  endloop
endfacet
endsolid tetra
";

    /// A binary STL file of `n` copies of one triangle.
    fn binary(n: usize) -> Vec<u8> {
        let mut b = vec![0u8; 80];
        b.extend_from_slice(&(n as u32).to_le_bytes());
        for _ in 0..n {
            b.extend_from_slice(&[0u8; 12]);
            for v in [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
                for x in v {
                    b.extend_from_slice(&x.to_le_bytes());
                }
            }
            b.extend_from_slice(&[0u8; 2]);
        }
        b
    }

    #[test]
    fn ascii_and_oversized_binary_stl_are_read_and_others_left_to_mujoco() {
        assert!(stl_beyond_mujoco(TETRA_ASCII.as_bytes()));
        let m = read_stl(TETRA_ASCII.as_bytes()).unwrap();
        assert_eq!(m.vertices.len(), 4);
        assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3], [0, 3, 1], [2, 1, 3]]);
        assert!(!stl_beyond_mujoco(&binary(3)));
        assert_eq!(read_stl(&binary(3)).unwrap().faces, vec![[0, 1, 2]; 3]);
        let big = binary(MUJOCO_STL_TRIANGLES + 1);
        assert!(stl_beyond_mujoco(&big));
        let m = read_stl(&big).unwrap();
        assert_eq!(
            (m.vertices.len(), m.faces.len()),
            (3, MUJOCO_STL_TRIANGLES + 1)
        );
    }

    #[test]
    fn broken_stl_files_are_errors() {
        let short = TETRA_ASCII.replace("vertex 0 0 1\n  endloop\nendfacet\nendsolid", "endsolid");
        assert_eq!(
            read_stl(short.as_bytes()).unwrap_err(),
            "its 11 vertices do not make whole triangles"
        );
        let bad = TETRA_ASCII.replacen("vertex 0 1 0", "vertex 0 one 0", 1);
        assert_eq!(
            read_stl(bad.as_bytes()).unwrap_err(),
            "line 5: expected 'vertex X Y Z'"
        );
        assert_eq!(
            read_stl(b"solid x\nendsolid x\n").unwrap_err(),
            "holds no triangles"
        );
        let nan = TETRA_ASCII.replacen("vertex 0 1 0", "vertex 0 nan 0", 1);
        assert_eq!(
            read_stl(nan.as_bytes()).unwrap_err(),
            "vertex coordinate NaN, expected a finite number"
        );
    }

    #[test]
    fn attributes_list_the_vertices_then_the_faces() {
        let m = TriangleMesh {
            vertices: vec![[0.0, 6e-18, 0.0], [1.5, 0.0, 0.0], [0.0, 1.0, -2e7]],
            faces: vec![[0, 1, 2]],
        };
        assert_eq!(
            m.mjcf_attributes(),
            "vertex=\"0 6e-18 0 1.5 0 0 0 1 -2e7\" face=\"0 1 2\""
        );
    }
}
