//! The map as `grid_map_msgs/GridMap`: one `Float32MultiArray` per layer, column-major,
//! cell (0, 0) at the window's +x, +y corner, rows along −x and columns along −y, the pose
//! at the window's centre, NaN where a value is unknown (`docs/ros2.md` lists the layers).

use terraspec_ipc::frame::Pose;
use terraspec_ipc::map::{Cell, MapHeader, NO_CLASS};

use super::cdr::CdrWriter;
use super::messages::{write_header, write_pose};

/// A group of layers the config may ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LayerGroup {
    /// `elevation`: NaN (the ground model is a plane and knows no height).
    Elevation,
    /// `class`: the most likely class's id.
    Class,
    /// `class_<name>`: each class's probability.
    ClassProbabilities,
    /// `condition_<name>`: each surface condition's probability.
    ConditionProbabilities,
    /// `friction`: the fused friction coefficient.
    Friction,
    /// `friction_std`: its standard deviation.
    FrictionStd,
    /// `novelty`: how unlike the training data the cell looked, in [0, 1].
    Novelty,
    /// `observations`: how many views were fused (0 for a cell never seen).
    Observations,
    /// `age`: seconds from the cell's last observation to the message's stamp.
    Age,
    /// `provenance`: the cell's provenance bits (`terraspec_ipc::map::provenance`).
    Provenance,
}

impl LayerGroup {
    /// Every group, in message order.
    pub const ALL: [LayerGroup; 10] = [
        LayerGroup::Elevation,
        LayerGroup::Class,
        LayerGroup::ClassProbabilities,
        LayerGroup::ConditionProbabilities,
        LayerGroup::Friction,
        LayerGroup::FrictionStd,
        LayerGroup::Novelty,
        LayerGroup::Observations,
        LayerGroup::Age,
        LayerGroup::Provenance,
    ];

    /// The config's name of the group.
    pub fn name(self) -> &'static str {
        match self {
            LayerGroup::Elevation => "elevation",
            LayerGroup::Class => "class",
            LayerGroup::ClassProbabilities => "class_probabilities",
            LayerGroup::ConditionProbabilities => "condition_probabilities",
            LayerGroup::Friction => "friction",
            LayerGroup::FrictionStd => "friction_std",
            LayerGroup::Novelty => "novelty",
            LayerGroup::Observations => "observations",
            LayerGroup::Age => "age",
            LayerGroup::Provenance => "provenance",
        }
    }

    /// The group a config name names.
    pub fn parse(name: &str) -> Option<LayerGroup> {
        LayerGroup::ALL.into_iter().find(|g| g.name() == name)
    }
}

/// What one layer holds: a group's one layer, or one class's or condition's probability.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Layer {
    One(LayerGroup),
    ClassProbability(usize),
    ConditionProbability(usize),
}

impl Layer {
    /// The layer's value for `cell` in a message stamped `stamp_ns`.
    fn value(self, cell: &Cell, stamp_ns: u64) -> f32 {
        if self == Layer::One(LayerGroup::Observations) {
            return cell.observations as f32;
        }
        if !cell.is_observed() {
            return f32::NAN;
        }
        match self {
            Layer::ClassProbability(i) => cell.class_probs[i],
            Layer::ConditionProbability(i) => cell.condition_probs[i],
            Layer::One(g) => match g {
                LayerGroup::Class if cell.class_id == NO_CLASS => f32::NAN,
                LayerGroup::Class => f32::from(cell.class_id),
                LayerGroup::Friction => cell.friction_mean,
                LayerGroup::FrictionStd => cell.friction_std,
                LayerGroup::Novelty => cell.novelty,
                LayerGroup::Observations => cell.observations as f32,
                LayerGroup::Age if cell.last_observed_ns == 0 => f32::NAN,
                LayerGroup::Age => (stamp_ns.saturating_sub(cell.last_observed_ns) as f64 * 1e-9) as f32,
                LayerGroup::Provenance => f32::from(cell.provenance),
                // Elevation: the ground is a plane; the probability groups are split above.
                LayerGroup::Elevation | LayerGroup::ClassProbabilities | LayerGroup::ConditionProbabilities => f32::NAN,
            },
        }
    }
}

/// A layer name from a class or condition name: lowercase ASCII letters, digits and `_`.
fn layer_name(prefix: &str, name: &str) -> String {
    let clean: String =
        name.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '_' }).collect();
    format!("{prefix}_{clean}")
}

/// The layers of `groups` for a map with the classes and conditions of `header`.
fn layers(groups: &[LayerGroup], header: &MapHeader) -> Vec<(String, Layer)> {
    let mut out = Vec::new();
    for g in LayerGroup::ALL.into_iter().filter(|g| groups.contains(g)) {
        match g {
            LayerGroup::ClassProbabilities => {
                for i in 0..header.class_count as usize {
                    out.push((layer_name("class", header.class_name(i)), Layer::ClassProbability(i)));
                }
            }
            LayerGroup::ConditionProbabilities => {
                for i in 0..header.condition_count as usize {
                    out.push((layer_name("condition", header.condition_name(i)), Layer::ConditionProbability(i)));
                }
            }
            _ => out.push((g.name().to_string(), Layer::One(g))),
        }
    }
    out
}

/// Encodes the window `header` describes, its cells in row-major order from the lower-left
/// corner (`MapReplica::row_major`), as a GridMap in frame `frame_id` stamped `stamp_ns`.
pub fn encode(header: &MapHeader, cells: &[Cell], groups: &[LayerGroup], frame_id: &str, stamp_ns: u64) -> Vec<u8> {
    let (w, h) = (header.width as usize, header.height as usize);
    assert_eq!(cells.len(), w * h, "a whole window");
    let res = f64::from(header.resolution);
    let layers = layers(groups, header);
    let mut out = CdrWriter::with_capacity(256 + layers.len() * (64 + 4 * w * h));
    write_header(&mut out, stamp_ns, frame_id);
    out.f64(res);
    out.f64(w as f64 * res);
    out.f64(h as f64 * res);
    let centre = Pose::planar(header.origin_x + w as f64 * res / 2.0, header.origin_y + h as f64 * res / 2.0, 0.0);
    write_pose(&mut out, &centre);
    out.count(layers.len());
    for (name, _) in &layers {
        out.string(name);
    }
    // A cell is valid where the map knows its friction (or its class, without friction).
    let basic = ["friction", "class"].into_iter().find(|b| layers.iter().any(|(n, _)| n == b));
    out.count(usize::from(basic.is_some()));
    if let Some(b) = basic {
        out.string(b);
    }
    out.count(layers.len());
    let mut values = Vec::with_capacity(w * h);
    for (_, layer) in &layers {
        out.count(2);
        out.string("column_index");
        out.u32(h as u32);
        out.u32((w * h) as u32);
        out.string("row_index");
        out.u32(w as u32);
        out.u32(w as u32);
        out.u32(0); // data_offset
        values.clear();
        // Column j runs along −y (window row h-1-j), row i along −x (window column w-1-i).
        for j in 0..h {
            let row = &cells[(h - 1 - j) * w..(h - j) * w];
            values.extend(row.iter().rev().map(|c| layer.value(c, stamp_ns)));
        }
        out.f32_seq(&values);
    }
    out.u16(0); // outer_start_index: the data is unrolled
    out.u16(0); // inner_start_index
    out.finish()
}

#[cfg(test)]
mod tests {
    use terraspec_ipc::map::cell_flags;

    use super::super::dynamic::{decode, Value};
    use super::*;

    fn header(w: u32, h: u32) -> MapHeader {
        let mut header =
            MapHeader { width: w, height: h, resolution: 0.5, origin_x: 10.0, origin_y: -4.0, ..MapHeader::default() };
        header.class_count = 2;
        header.class_names[0][..5].copy_from_slice(b"grass");
        header.class_names[1][..8].copy_from_slice(b"Wet Rock");
        header.condition_count = 1;
        header.condition_names[0][..3].copy_from_slice(b"dry");
        header
    }

    /// The value grid_map's convention puts at (row i, column j) of a layer: the cell whose
    /// centre is at x = centre_x + length_x/2 − (i + ½)·res, y likewise, found here by its
    /// coordinates, independently of the encoder's loop.
    fn expected_at(header: &MapHeader, cells: &[Cell], i: usize, j: usize) -> &'static str {
        let res = f64::from(header.resolution);
        let (w, h) = (header.width as usize, header.height as usize);
        let cx = header.origin_x + w as f64 * res / 2.0;
        let cy = header.origin_y + h as f64 * res / 2.0;
        let x = cx + w as f64 * res / 2.0 - (i as f64 + 0.5) * res;
        let y = cy + h as f64 * res / 2.0 - (j as f64 + 0.5) * res;
        let col = ((x - header.origin_x) / res).floor() as usize;
        let row = ((y - header.origin_y) / res).floor() as usize;
        let cell = &cells[row * w + col];
        if cell.is_observed() {
            "observed"
        } else {
            "unknown"
        }
    }

    #[test]
    fn layers_are_column_major_from_the_far_corner_and_decode_by_the_definition() {
        let header = header(3, 2);
        let mut cells = vec![Cell::UNOBSERVED; 6];
        // Window (col 2, row 1) is the +x, +y corner; (col 0, row 0) the lower-left.
        for (idx, friction) in [(5usize, 0.9f32), (0, 0.1), (1, 0.2)] {
            cells[idx].flags = cell_flags::OBSERVED;
            cells[idx].friction_mean = friction;
            cells[idx].class_id = 1;
            cells[idx].observations = 3;
            cells[idx].last_observed_ns = 1_000_000_000;
        }
        let bytes = encode(&header, &cells, &LayerGroup::ALL, "map", 3_500_000_000);
        let v = decode("grid_map_msgs/msg/GridMap", &bytes).unwrap();
        let names: Vec<String> = v
            .get("layers")
            .unwrap()
            .list()
            .iter()
            .map(|n| match n {
                Value::Str(s) => s.clone(),
                _ => panic!("a string"),
            })
            .collect();
        assert_eq!(
            names,
            [
                "elevation",
                "class",
                "class_grass",
                "class_wet_rock",
                "condition_dry",
                "friction",
                "friction_std",
                "novelty",
                "observations",
                "age",
                "provenance"
            ]
        );
        assert_eq!(v.get("basic_layers").unwrap().list(), &[Value::Str("friction".into())]);
        let info = v.get("info").unwrap();
        assert_eq!(info.get("length_x").unwrap().num(), 1.5);
        assert_eq!(info.get("length_y").unwrap().num(), 1.0);
        let position = info.get("pose").unwrap().get("position").unwrap();
        assert_eq!((position.get("x").unwrap().num(), position.get("y").unwrap().num()), (10.75, -3.5));
        let friction = &v.get("data").unwrap().list()[5];
        let dims = friction.get("layout").unwrap().get("dim").unwrap().list();
        assert_eq!(dims[0].get("label"), Some(&Value::Str("column_index".into())));
        assert_eq!((dims[0].get("size").unwrap().num(), dims[0].get("stride").unwrap().num()), (2.0, 6.0));
        assert_eq!((dims[1].get("size").unwrap().num(), dims[1].get("stride").unwrap().num()), (3.0, 3.0));
        let data: Vec<f64> = friction.get("data").unwrap().list().iter().map(Value::num).collect();
        let rows = 3;
        for j in 0..2 {
            for i in 0..3 {
                let value = data[j * rows + i];
                match expected_at(&header, &cells, i, j) {
                    "observed" => assert!(value.is_finite(), "({i}, {j})"),
                    _ => assert!(value.is_nan(), "({i}, {j})"),
                }
            }
        }
        assert_eq!(data[0], 0.9f32 as f64, "(0, 0) is the +x, +y corner");
        assert_eq!(data[rows + 2], 0.1f32 as f64, "(2, 1) is the lower-left corner");
        let age = &v.get("data").unwrap().list()[9];
        assert_eq!(age.get("data").unwrap().list()[0].num(), 2.5);
        let observations = &v.get("data").unwrap().list()[8];
        assert_eq!(observations.get("data").unwrap().list()[1].num(), 0.0, "never seen: 0, not unknown");
        assert_eq!(v.get("outer_start_index").unwrap().num(), 0.0);
    }

    #[test]
    fn a_layer_subset_keeps_message_order() {
        let header = header(1, 1);
        let groups = [LayerGroup::Friction, LayerGroup::Class];
        let v = decode("grid_map_msgs/msg/GridMap", &encode(&header, &[Cell::UNOBSERVED], &groups, "map", 1)).unwrap();
        assert_eq!(v.get("layers").unwrap().list(), &[Value::Str("class".into()), Value::Str("friction".into())]);
        assert_eq!(LayerGroup::parse("age"), Some(LayerGroup::Age));
        assert_eq!(LayerGroup::parse("height"), None);
    }
}
