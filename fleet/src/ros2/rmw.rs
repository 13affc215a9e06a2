//! rmw_zenoh's protocol on plain Zenoh: the key expression of a topic, the liveliness tokens
//! that make a node and its endpoints visible to `ros2 node list` / `ros2 topic list`, the
//! QoS string inside them, and the attachment every sample carries (`docs/ros2.md`).

use zenoh::bytes::ZBytes;
use zenoh_ext::{z_deserialize, z_serialize};

/// Which rmw_zenoh a peer runs: the two never match each other's keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Distro {
    /// Jazzy and later (rmw_zenoh 0.2+): keys end in the type's RIHS01 hash.
    Jazzy,
    /// Humble (rmw_zenoh 0.1): keys end in `TypeHashNotSupported`.
    Humble,
}

impl Distro {
    /// Parses the config's `ros2.distro`.
    pub fn parse(s: &str) -> Option<Distro> {
        match s {
            "jazzy" => Some(Distro::Jazzy),
            "humble" => Some(Distro::Humble),
            _ => None,
        }
    }

    /// The last chunk of a key: the hash, or Humble's placeholder.
    pub fn hash_chunk(self, rihs01: &str) -> &str {
        match self {
            Distro::Jazzy => rihs01,
            Distro::Humble => "TypeHashNotSupported",
        }
    }
}

/// `/` → `%`, as rmw_zenoh writes names inside a liveliness token.
fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// The data key of a topic: `<domain>/<topic without its outer slashes>/<dds type>/<hash>`.
pub fn topic_key(domain: u32, topic: &str, dds_type: &str, hash_chunk: &str) -> String {
    format!("{domain}/{}/{dds_type}/{hash_chunk}", topic.trim_matches('/'))
}

/// A topic's QoS as a liveliness token carries it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Reliable (else best effort).
    pub reliable: bool,
    /// TRANSIENT_LOCAL (else volatile).
    pub transient_local: bool,
    /// KEEP_LAST depth.
    pub depth: usize,
}

/// rmw_zenoh's default history depth, which its QoS strings leave out.
const DEFAULT_DEPTH: usize = 42;

impl Qos {
    /// `<reliability>:<durability>:<history>,<depth>:<deadline>:<lifespan>:<liveliness>`,
    /// each value left empty where it is rmw_zenoh's default (reliable, volatile,
    /// keep-last 42, infinite durations, automatic liveliness); 1 and 2 are the RMW enum
    /// values.
    pub fn encode(&self) -> String {
        let reliability = if self.reliable { "" } else { "2" };
        let durability = if self.transient_local { "1" } else { "" };
        let depth = if self.depth == DEFAULT_DEPTH { String::new() } else { self.depth.to_string() };
        format!("{reliability}:{durability}:,{depth}:,:,:,,")
    }
}

/// What kind of entity a token announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndpointKind {
    /// A publisher (`MP`).
    Publisher,
    /// A subscription (`MS`).
    Subscription,
}

/// One ROS 2 node as rmw_zenoh announces it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Node {
    /// `ROS_DOMAIN_ID`.
    pub domain: u32,
    /// The Zenoh session's id, as text.
    pub zid: String,
    /// The node's id within the session.
    pub id: u32,
    /// Its namespace (`/` for none).
    pub namespace: String,
    /// Its name.
    pub name: String,
}

impl Node {
    fn prefix(&self, entity: u32, kind: &str) -> String {
        let ns =
            if self.namespace == "/" || self.namespace.is_empty() { "%".to_string() } else { mangle(&self.namespace) };
        format!("@ros2_lv/{}/{}/{}/{entity}/{kind}/%/{ns}/{}", self.domain, self.zid, self.id, mangle(&self.name))
    }

    /// The node's own token: `@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/%/<ns>/<name>`.
    pub fn token(&self) -> String {
        self.prefix(self.id, "NN")
    }

    /// The token of endpoint `entity` of this node on `topic`:
    /// `…/<MP|MS>/%/<ns>/<name>/<topic mangled>/<dds type>/<hash>/<qos>`.
    pub fn endpoint_token(
        &self,
        entity: u32,
        kind: EndpointKind,
        topic: &str,
        dds_type: &str,
        hash_chunk: &str,
        qos: Qos,
    ) -> String {
        let kind = match kind {
            EndpointKind::Publisher => "MP",
            EndpointKind::Subscription => "MS",
        };
        format!(
            "{}/{}/{}/{}/{}",
            self.prefix(entity, kind),
            mangle(topic.trim_end_matches('/')),
            mangle(dds_type),
            hash_chunk,
            qos.encode()
        )
    }
}

/// An endpoint's GID as rmw_zenoh derives it: the XXH3-128 of its liveliness token, low
/// half first.
pub fn gid(token: &str) -> [u8; 16] {
    xxhash_rust::xxh3::xxh3_128(token.as_bytes()).to_le_bytes()
}

/// The attachment of one sample: sequence number, source time, publisher GID, written
/// positionally with Zenoh's serializer (rmw_zenoh 0.2.4 and later, and Humble's 0.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// The publisher's count of samples, from 1.
    pub sequence: i64,
    /// When it was sent (ns since the Unix epoch).
    pub source_timestamp_ns: i64,
    /// The publisher's GID.
    pub gid: [u8; 16],
}

impl Attachment {
    /// The bytes.
    pub fn encode(&self) -> ZBytes {
        z_serialize(&(self.sequence, self.source_timestamp_ns, self.gid))
    }

    /// Reads an attachment; `None` when it is not one.
    pub fn decode(bytes: &ZBytes) -> Option<Attachment> {
        let (sequence, source_timestamp_ns, gid) = z_deserialize::<(i64, i64, [u8; 16])>(bytes).ok()?;
        Some(Attachment { sequence, source_timestamp_ns, gid })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node() -> Node {
        Node { domain: 0, zid: "1234567890abcdef".into(), id: 0, namespace: "/".into(), name: "terraspec".into() }
    }

    #[test]
    fn keys_and_tokens_have_rmw_zenohs_shape() {
        let hash = "RIHS01_00";
        assert_eq!(
            topic_key(0, "/terraspec/grid_map", "grid_map_msgs::msg::dds_::GridMap_", Distro::Jazzy.hash_chunk(hash)),
            "0/terraspec/grid_map/grid_map_msgs::msg::dds_::GridMap_/RIHS01_00"
        );
        assert_eq!(Distro::Humble.hash_chunk(hash), "TypeHashNotSupported");
        assert_eq!(node().token(), "@ros2_lv/0/1234567890abcdef/0/0/NN/%/%/terraspec");
        let qos = Qos { reliable: true, transient_local: true, depth: 1 };
        assert_eq!(qos.encode(), ":1:,1:,:,:,,");
        assert_eq!(Qos { reliable: false, transient_local: false, depth: 42 }.encode(), "2::,:,:,:,,");
        let mut n = node();
        n.namespace = "/robot1".into();
        assert_eq!(
            n.endpoint_token(3, EndpointKind::Publisher, "/terraspec/grid_map", "g::msg::dds_::G_", hash, qos),
            "@ros2_lv/0/1234567890abcdef/0/3/MP/%/%robot1/terraspec/%terraspec%grid_map/g::msg::dds_::G_/RIHS01_00/:1:,1:,:,:,,"
        );
    }

    #[test]
    fn attachments_round_trip_and_junk_is_not_one() {
        let a = Attachment { sequence: 7, source_timestamp_ns: 1_700_000_000_000_000_000, gid: gid("x") };
        let bytes = a.encode();
        // 8 + 8 + a one-byte length 16 + 16.
        assert_eq!(bytes.len(), 33);
        assert_eq!(Attachment::decode(&bytes), Some(a));
        assert_eq!(Attachment::decode(&ZBytes::from(vec![1u8, 2, 3])), None);
        assert_ne!(gid("a"), gid("b"));
    }
}
