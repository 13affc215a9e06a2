//! The ROS 2 message definitions terraspec speaks (`fleet/msg/`, sources named in its
//! README), parsed from their `.msg` text, and the RIHS01 type hash computed from them the
//! way `rosidl_generator_type_description` does: SHA-256 of the type description as JSON
//! (the type, then every type it refers to, sorted by name), written with `", "` and
//! `": "` separators.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use sha2::{Digest, Sha256};

/// Every definition, as (`<package>/msg/<Name>`, `.msg` text).
const DEFINITIONS: [(&str, &str); 24] = [
    ("builtin_interfaces/msg/Time", include_str!("../../msg/builtin_interfaces/Time.msg")),
    ("std_msgs/msg/Header", include_str!("../../msg/std_msgs/Header.msg")),
    ("std_msgs/msg/MultiArrayDimension", include_str!("../../msg/std_msgs/MultiArrayDimension.msg")),
    ("std_msgs/msg/MultiArrayLayout", include_str!("../../msg/std_msgs/MultiArrayLayout.msg")),
    ("std_msgs/msg/Float32MultiArray", include_str!("../../msg/std_msgs/Float32MultiArray.msg")),
    ("geometry_msgs/msg/Point", include_str!("../../msg/geometry_msgs/Point.msg")),
    ("geometry_msgs/msg/Vector3", include_str!("../../msg/geometry_msgs/Vector3.msg")),
    ("geometry_msgs/msg/Quaternion", include_str!("../../msg/geometry_msgs/Quaternion.msg")),
    ("geometry_msgs/msg/Pose", include_str!("../../msg/geometry_msgs/Pose.msg")),
    ("geometry_msgs/msg/PoseWithCovariance", include_str!("../../msg/geometry_msgs/PoseWithCovariance.msg")),
    ("geometry_msgs/msg/Twist", include_str!("../../msg/geometry_msgs/Twist.msg")),
    ("geometry_msgs/msg/TwistWithCovariance", include_str!("../../msg/geometry_msgs/TwistWithCovariance.msg")),
    ("geometry_msgs/msg/Transform", include_str!("../../msg/geometry_msgs/Transform.msg")),
    ("geometry_msgs/msg/TransformStamped", include_str!("../../msg/geometry_msgs/TransformStamped.msg")),
    ("tf2_msgs/msg/TFMessage", include_str!("../../msg/tf2_msgs/TFMessage.msg")),
    ("nav_msgs/msg/Odometry", include_str!("../../msg/nav_msgs/Odometry.msg")),
    ("nav_msgs/msg/MapMetaData", include_str!("../../msg/nav_msgs/MapMetaData.msg")),
    ("nav_msgs/msg/OccupancyGrid", include_str!("../../msg/nav_msgs/OccupancyGrid.msg")),
    ("sensor_msgs/msg/Image", include_str!("../../msg/sensor_msgs/Image.msg")),
    ("sensor_msgs/msg/CompressedImage", include_str!("../../msg/sensor_msgs/CompressedImage.msg")),
    ("sensor_msgs/msg/RegionOfInterest", include_str!("../../msg/sensor_msgs/RegionOfInterest.msg")),
    ("sensor_msgs/msg/CameraInfo", include_str!("../../msg/sensor_msgs/CameraInfo.msg")),
    ("grid_map_msgs/msg/GridMapInfo", include_str!("../../msg/grid_map_msgs/GridMapInfo.msg")),
    ("grid_map_msgs/msg/GridMap", include_str!("../../msg/grid_map_msgs/GridMap.msg")),
];

/// A primitive field type, with its `type_description_interfaces/FieldType` id.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Primitive {
    /// `int8`.
    Int8 = 2,
    /// `uint8` (also `char`).
    Uint8 = 3,
    /// `int16`.
    Int16 = 4,
    /// `uint16`.
    Uint16 = 5,
    /// `int32`.
    Int32 = 6,
    /// `uint32`.
    Uint32 = 7,
    /// `int64`.
    Int64 = 8,
    /// `uint64`.
    Uint64 = 9,
    /// `float32`.
    Float32 = 10,
    /// `float64`.
    Float64 = 11,
    /// `bool`.
    Bool = 15,
    /// `byte`.
    Byte = 16,
    /// `string` (unbounded).
    String = 17,
}

impl Primitive {
    fn parse(name: &str) -> Option<Primitive> {
        Some(match name {
            "int8" => Primitive::Int8,
            "uint8" | "char" => Primitive::Uint8,
            "int16" => Primitive::Int16,
            "uint16" => Primitive::Uint16,
            "int32" => Primitive::Int32,
            "uint32" => Primitive::Uint32,
            "int64" => Primitive::Int64,
            "uint64" => Primitive::Uint64,
            "float32" => Primitive::Float32,
            "float64" => Primitive::Float64,
            "bool" => Primitive::Bool,
            "byte" => Primitive::Byte,
            "string" => Primitive::String,
            _ => return None,
        })
    }
}

/// What one element of a field is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Element {
    /// A primitive.
    Primitive(Primitive),
    /// Another message, by its full name.
    Nested(String),
}

/// How many elements a field holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Multiplicity {
    /// One.
    Single,
    /// A fixed-size array (`T[N]`).
    Array(usize),
    /// An unbounded sequence (`T[]`).
    Sequence,
}

/// One field of a message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    /// Its name.
    pub name: String,
    /// Its element type.
    pub element: Element,
    /// How many.
    pub multiplicity: Multiplicity,
}

impl Field {
    /// The `type_id` of the type description: the element's id, plus 48 for an array, 144
    /// for an unbounded sequence; 1 is a nested type.
    fn type_id(&self) -> u32 {
        let base = match &self.element {
            Element::Primitive(p) => *p as u32,
            Element::Nested(_) => 1,
        };
        base + match self.multiplicity {
            Multiplicity::Single => 0,
            Multiplicity::Array(_) => 48,
            Multiplicity::Sequence => 144,
        }
    }
}

/// A definition that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{type_name} line {line}: {message}")]
pub struct DefinitionError {
    /// The message type.
    pub type_name: String,
    /// 1-based line.
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

/// Parses the `.msg` text of `type_name` (`<package>/msg/<Name>`): its fields in order.
/// Comments, blank lines and constants are skipped; a nested type without a package is in
/// `type_name`'s package.
pub fn parse(type_name: &str, text: &str) -> Result<Vec<Field>, DefinitionError> {
    let package = type_name.split('/').next().unwrap_or_default();
    let mut fields = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let fail = |message: String| DefinitionError { type_name: type_name.into(), line: n + 1, message };
        let line = raw.split('#').next().unwrap_or_default().trim();
        if line.is_empty() {
            continue;
        }
        let mut words = line.split_whitespace();
        let (Some(ty), Some(name)) = (words.next(), words.next()) else {
            return Err(fail(format!("expected `<type> <name>`, got {line:?}")));
        };
        if name.contains('=') || words.clone().next().is_some_and(|w| w.starts_with('=')) {
            continue; // a constant
        }
        let (element, multiplicity) = match ty.split_once('[') {
            None => (ty, Multiplicity::Single),
            Some((element, "]")) => (element, Multiplicity::Sequence),
            Some((element, rest)) => {
                let size = rest.strip_suffix(']').and_then(|s| s.parse::<usize>().ok());
                match size {
                    Some(size) => (element, Multiplicity::Array(size)),
                    None => return Err(fail(format!("unsupported array {ty:?} (bounded sequences are not used)"))),
                }
            }
        };
        let element = match Primitive::parse(element) {
            Some(p) => Element::Primitive(p),
            None if element.contains('<') => return Err(fail(format!("bounded strings are not used: {element:?}"))),
            None => match element.split_once('/') {
                Some((pkg, name)) => Element::Nested(format!("{pkg}/msg/{name}")),
                None => Element::Nested(format!("{package}/msg/{element}")),
            },
        };
        fields.push(Field { name: name.into(), element, multiplicity });
    }
    Ok(fields)
}

/// Every committed definition, parsed.
#[derive(Debug, Clone)]
pub struct Registry {
    types: BTreeMap<String, Vec<Field>>,
}

impl Registry {
    /// Parses [`DEFINITIONS`]; every nested type must be among them.
    pub fn load() -> Registry {
        let types = DEFINITIONS
            .iter()
            .map(|(name, text)| ((*name).to_string(), parse(name, text).expect("the committed definitions parse")))
            .collect::<BTreeMap<_, _>>();
        let registry = Registry { types };
        for fields in registry.types.values() {
            for f in fields {
                if let Element::Nested(n) = &f.element {
                    assert!(registry.types.contains_key(n), "{n} is referred to but not committed");
                }
            }
        }
        registry
    }

    /// The fields of `type_name`.
    #[cfg(test)]
    pub fn fields(&self, type_name: &str) -> Option<&[Field]> {
        self.types.get(type_name).map(Vec::as_slice)
    }

    /// The RIHS01 hash of `type_name`: `RIHS01_<64 lowercase hex>`.
    pub fn type_hash(&self, type_name: &str) -> Option<String> {
        let digest = Sha256::digest(self.description_json(type_name)?.as_bytes());
        let mut out = String::from("RIHS01_");
        for b in digest {
            let _ = write!(out, "{b:02x}");
        }
        Some(out)
    }

    /// The type description of `type_name` as the JSON the hash is taken of.
    fn description_json(&self, type_name: &str) -> Option<String> {
        let mut referenced = BTreeMap::new();
        self.collect(type_name, &mut referenced)?;
        referenced.remove(type_name);
        let mut out = String::from("{\"type_description\": ");
        self.write_struct(type_name, &mut out)?;
        out.push_str(", \"referenced_type_descriptions\": [");
        for (i, name) in referenced.keys().enumerate() {
            if i > 0 {
                out.push_str(", ");
            }
            self.write_struct(name, &mut out)?;
        }
        out.push_str("]}");
        Some(out)
    }

    fn collect(&self, type_name: &str, seen: &mut BTreeMap<String, ()>) -> Option<()> {
        if seen.insert(type_name.to_string(), ()).is_some() {
            return Some(());
        }
        for f in self.types.get(type_name)? {
            if let Element::Nested(n) = &f.element {
                self.collect(n, seen)?;
            }
        }
        Some(())
    }

    fn write_struct(&self, type_name: &str, out: &mut String) -> Option<()> {
        let fields = self.types.get(type_name)?;
        let _ = write!(out, "{{\"type_name\": \"{type_name}\", \"fields\": [");
        for (i, f) in fields.iter().enumerate() {
            if i > 0 {
                out.push_str(", ");
            }
            let capacity = match f.multiplicity {
                Multiplicity::Array(n) => n,
                _ => 0,
            };
            let nested = match &f.element {
                Element::Nested(n) => n.as_str(),
                Element::Primitive(_) => "",
            };
            let _ = write!(
                out,
                "{{\"name\": \"{}\", \"type\": {{\"type_id\": {}, \"capacity\": {capacity}, \"string_capacity\": 0, \"nested_type_name\": \"{nested}\"}}}}",
                f.name,
                f.type_id()
            );
        }
        out.push_str("]}");
        Some(())
    }
}

/// The DDS name rmw_zenoh puts in key expressions: `pkg/msg/Name` → `pkg::msg::dds_::Name_`.
pub fn dds_type_name(type_name: &str) -> String {
    let mut parts: Vec<&str> = type_name.split('/').collect();
    let name = parts.pop().unwrap_or_default();
    format!("{}::dds_::{name}_", parts.join("::"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_definition_parses_and_hashes() {
        let r = Registry::load();
        for (name, _) in DEFINITIONS {
            let hash = r.type_hash(name).unwrap();
            assert_eq!(hash.len(), 7 + 64, "{name}");
        }
        let grid_map = r.fields("grid_map_msgs/msg/GridMap").unwrap();
        let names: Vec<&str> = grid_map.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(
            names,
            ["header", "info", "layers", "basic_layers", "data", "outer_start_index", "inner_start_index"]
        );
        assert_eq!(grid_map[4].element, Element::Nested("std_msgs/msg/Float32MultiArray".into()));
        assert_eq!(grid_map[4].multiplicity, Multiplicity::Sequence);
    }

    /// The hashes `rosbags` 0.11.9's built-in Jazzy type store computes from its own copy
    /// of these definitions (the Python tier checks every committed type live).
    #[test]
    fn hashes_match_rosbags_jazzy_store() {
        let r = Registry::load();
        assert_eq!(
            r.type_hash("builtin_interfaces/msg/Time").unwrap(),
            "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197"
        );
        assert_eq!(
            r.type_hash("std_msgs/msg/Header").unwrap(),
            "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01"
        );
        assert_eq!(
            r.type_hash("sensor_msgs/msg/Image").unwrap(),
            "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
        );
    }

    /// The hash rmw_zenoh's README shows in its key expression example
    /// (`0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66…`): an independent source.
    #[test]
    fn std_msgs_string_hashes_to_its_well_known_value() {
        let r = parse("std_msgs/msg/String", "string data\n").unwrap();
        let registry = Registry { types: [("std_msgs/msg/String".to_string(), r)].into_iter().collect() };
        assert_eq!(
            registry.type_hash("std_msgs/msg/String").unwrap(),
            "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
    }

    #[test]
    fn comments_constants_and_defaults_do_not_count_and_bad_lines_are_named() {
        let fields =
            parse("p/msg/T", "# a comment\nuint8 A=1\nint32 B = 2\nfloat64 w 1  # default\nT2[4] xs\n").unwrap();
        assert_eq!(fields.len(), 2);
        assert_eq!(fields[0].name, "w");
        assert_eq!(fields[1].element, Element::Nested("p/msg/T2".into()));
        assert_eq!(fields[1].multiplicity, Multiplicity::Array(4));
        let e = parse("p/msg/T", "uint8 ok\nlonely\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(parse("p/msg/T", "string<=5 s\n").is_err());
        assert!(parse("p/msg/T", "int32[<=3] s\n").is_err());
    }

    #[test]
    fn dds_names_follow_rmw_zenoh() {
        assert_eq!(dds_type_name("grid_map_msgs/msg/GridMap"), "grid_map_msgs::msg::dds_::GridMap_");
    }
}
