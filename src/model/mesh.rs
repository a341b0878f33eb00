//! 1-D mesh of the cantilever with a node on every patch edge, the stack and the accelerometer.

use super::config::BeamConfig;

/// One beam element with its section properties.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Element {
    /// Left node x [m].
    pub x0: f64,
    /// Element length [m].
    pub length: f64,
    /// Bending stiffness EI [N m²].
    pub ei: f64,
    /// Mass per unit length ρA [kg/m].
    pub rho_a: f64,
    /// Index of the patch pair covering this element, if any.
    pub patch: Option<usize>,
}

/// Nodes (x = 0 is the clamp) and the elements between them.
#[derive(Debug, Clone)]
pub struct Mesh {
    /// Node positions, strictly increasing, first 0 and last the tip.
    pub nodes: Vec<f64>,
    /// `nodes.len() - 1` elements.
    pub elements: Vec<Element>,
}

/// Section properties of the bare beam: (EI, ρA).
pub fn bare_section(cfg: &BeamConfig) -> (f64, f64) {
    let b = &cfg.beam;
    let i = b.width * b.thickness.powi(3) / 12.0;
    (b.youngs_modulus * i, b.density * b.width * b.thickness)
}

/// Section properties of a laminated patch region: the beam with one piezo layer bonded on
/// each face (actuator on top, sensor below), symmetric so the neutral axis stays central.
pub fn laminated_section(cfg: &BeamConfig) -> (f64, f64) {
    let (ei_b, rho_a_b) = bare_section(cfg);
    let p = &cfg.piezo;
    let d = 0.5 * (cfg.beam.thickness + p.thickness);
    let i_layer = p.width * p.thickness.powi(3) / 12.0 + p.width * p.thickness * d * d;
    let ei = ei_b + 2.0 * p.youngs_modulus * i_layer;
    let rho_a = rho_a_b + 2.0 * p.density * p.width * p.thickness;
    (ei, rho_a)
}

impl Mesh {
    /// Builds the mesh from the rig description.
    pub fn build(cfg: &BeamConfig) -> Self {
        let len = cfg.beam.length;
        let mut bps = vec![0.0, len, cfg.stack.position, cfg.accelerometer.position];
        for p in &cfg.patches {
            bps.push(p.start);
            bps.push(p.start + p.length);
        }
        bps.iter_mut().for_each(|x| *x = x.clamp(0.0, len));
        bps.sort_by(f64::total_cmp);
        bps.dedup_by(|a, b| (*a - *b).abs() < 1e-9 * len);
        let mut nodes = vec![0.0];
        for w in bps.windows(2) {
            let seg = w[1] - w[0];
            let n = ((cfg.mesh.elements as f64 * seg / len).round() as usize).max(1);
            for k in 1..=n {
                nodes.push(if k == n {
                    w[1]
                } else {
                    w[0] + seg * k as f64 / n as f64
                });
            }
        }
        let bare = bare_section(cfg);
        let lam = laminated_section(cfg);
        let elements = nodes
            .windows(2)
            .map(|w| {
                let mid = 0.5 * (w[0] + w[1]);
                let patch = cfg
                    .patches
                    .iter()
                    .position(|p| mid > p.start && mid < p.start + p.length);
                let (ei, rho_a) = if patch.is_some() { lam } else { bare };
                Element {
                    x0: w[0],
                    length: w[1] - w[0],
                    ei,
                    rho_a,
                    patch,
                }
            })
            .collect();
        Mesh { nodes, elements }
    }

    /// Index of the node at (nearest to) `x`.
    pub fn node_at(&self, x: f64) -> usize {
        let mut best = 0;
        for (i, n) in self.nodes.iter().enumerate() {
            if (n - x).abs() < (self.nodes[best] - x).abs() {
                best = i;
            }
        }
        best
    }
}
