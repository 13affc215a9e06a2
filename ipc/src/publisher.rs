//! Who published a map message: the name of the iceoryx2 node that sent it.
//!
//! The openers in [`crate::transport`] refuse a service created with settings other than
//! terraspec's, and, with [`crate::transport::IPC_OWNER_ENV`], one another user created. A
//! same-user squatter that copies terraspec's exact settings and holds the only publisher
//! slot passes both; its samples still carry its node's id, and a node's name is in its
//! iceoryx2 node file. A reader therefore applies a map message only when the node that
//! sent it is named [`DAEMON_NODE`]. A name is not a credential: a deliberate impostor of
//! the same user can name its node `terraspecd` too (docs/reliability.md, threat model).

use iceoryx2::config::Config;
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::{Node, NodeState, NodeView};
use iceoryx2::prelude::CallbackProgression;

use crate::transport::{Ipc, IpcNode};

/// The name of terraspecd's iceoryx2 node; map messages from any other node are refused.
pub const DAEMON_NODE: &str = "terraspecd";

/// Publishing nodes remembered; a map service has one publisher slot, so a few cover a
/// daemon, its restarts and a squatter.
const REMEMBERED: usize = 8;

/// Whether a node may publish the map.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    /// The node is named [`DAEMON_NODE`].
    Daemon,
    /// Another node, described for an error message (`node 'squatter'`, or why it could
    /// not be identified).
    Impostor(String),
}

/// The verdicts on the nodes that published to one reader, looked up once per node.
pub struct Publishers {
    config: Config,
    known: Vec<(u128, Verdict)>,
}

impl Publishers {
    /// Judges publishers in the iceoryx2 root `node` lives in.
    pub fn new(node: &IpcNode) -> Publishers {
        Publishers { config: node.config().clone(), known: Vec::with_capacity(REMEMBERED) }
    }

    /// The verdict on the node with `id` (the sample header's
    /// [`iceoryx2::service::header::publish_subscribe::Header`] node id). Looks the node up in
    /// iceoryx2's node list the first time, then answers from memory.
    pub fn judge(&mut self, id: UniqueNodeId) -> &Verdict {
        let index = match self.known.iter().position(|(known, _)| *known == id.value()) {
            Some(index) => index,
            None => {
                if self.known.len() == REMEMBERED {
                    self.known.remove(0);
                }
                self.known.push((id.value(), identify(&self.config, id)));
                self.known.len() - 1
            }
        };
        &self.known[index].1
    }
}

/// The verdict on node `id`, from its node file's details.
fn identify(config: &Config, id: UniqueNodeId) -> Verdict {
    let mut found: Option<Result<String, &'static str>> = None;
    let listed = Node::<Ipc>::list(config, |state| {
        if *state.node_id() != id {
            return CallbackProgression::Continue;
        }
        let details = match &state {
            NodeState::Alive(view) => view.details().clone(),
            NodeState::Dead(view) => view.details().clone(),
            NodeState::Inaccessible(_) => {
                found = Some(Err("its node file cannot be read"));
                return CallbackProgression::Stop;
            }
            NodeState::Undefined(_) => {
                found = Some(Err("its node is in an undefined state"));
                return CallbackProgression::Stop;
            }
        };
        found = Some(details.map(|d| d.name().as_str().to_string()).ok_or("its node has no details"));
        CallbackProgression::Stop
    });
    match (listed, found) {
        (_, Some(Ok(name))) if name == DAEMON_NODE => Verdict::Daemon,
        (_, Some(Ok(name))) => Verdict::Impostor(format!("node '{name}'")),
        (_, Some(Err(why))) => Verdict::Impostor(format!("an unidentified node ({why})")),
        (Err(e), None) => Verdict::Impostor(format!("an unidentified node (listing nodes failed: {e:?})")),
        (Ok(()), None) => Verdict::Impostor("an unidentified node (not in the node list)".into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport;

    #[test]
    fn a_node_is_judged_by_its_name_and_remembered() {
        let daemon = transport::create_node(DAEMON_NODE).unwrap();
        let squatter = transport::create_node("squatter").unwrap();
        let reader = transport::create_node("reader").unwrap();
        let mut publishers = Publishers::new(&reader);
        assert_eq!(publishers.judge(*daemon.id()), &Verdict::Daemon);
        assert_eq!(publishers.judge(*squatter.id()), &Verdict::Impostor("node 'squatter'".into()));
        // Remembered: the verdict stands once the node is gone.
        let id = *squatter.id();
        drop(squatter);
        assert_eq!(publishers.judge(id), &Verdict::Impostor("node 'squatter'".into()));
        assert_eq!(
            Publishers::new(&reader).judge(id),
            &Verdict::Impostor("an unidentified node (not in the node list)".into())
        );
    }
}
