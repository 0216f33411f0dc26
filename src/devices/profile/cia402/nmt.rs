//! CiA 301 network management: the NMT command, the heartbeat (boot-up) byte and SYNC
//! (docs/drives.md, "CiA 402", identifiers).

use crate::can::{CanId, Frame};

/// The NMT command's identifier.
pub const NMT_ID: u16 = 0x000;
/// SYNC's identifier (and the base of EMCY, `0x080 + node`).
pub const SYNC_ID: u16 = 0x080;
/// The base of the EMCY identifiers.
pub const EMCY_BASE: u16 = 0x080;
/// The base of the heartbeat / boot-up identifiers (`0x700 + node`).
pub const HEARTBEAT_BASE: u16 = 0x700;

/// An NMT command specifier.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NmtCommand {
    /// 0x01: to Operational.
    Start,
    /// 0x02: to Stopped.
    Stop,
    /// 0x80: to Pre-operational.
    PreOperational,
    /// 0x81.
    ResetNode,
    /// 0x82.
    ResetCommunication,
}

impl NmtCommand {
    pub fn specifier(self) -> u8 {
        match self {
            NmtCommand::Start => 0x01,
            NmtCommand::Stop => 0x02,
            NmtCommand::PreOperational => 0x80,
            NmtCommand::ResetNode => 0x81,
            NmtCommand::ResetCommunication => 0x82,
        }
    }

    pub fn from_specifier(cs: u8) -> Option<NmtCommand> {
        Some(match cs {
            0x01 => NmtCommand::Start,
            0x02 => NmtCommand::Stop,
            0x80 => NmtCommand::PreOperational,
            0x81 => NmtCommand::ResetNode,
            0x82 => NmtCommand::ResetCommunication,
            _ => return None,
        })
    }
}

/// The NMT state a node announces in its heartbeat byte.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NodeState {
    /// 0x00: the boot-up message.
    BootUp,
    /// 0x04.
    Stopped,
    /// 0x05.
    Operational,
    /// 0x7F.
    PreOperational,
}

impl NodeState {
    pub fn byte(self) -> u8 {
        match self {
            NodeState::BootUp => 0x00,
            NodeState::Stopped => 0x04,
            NodeState::Operational => 0x05,
            NodeState::PreOperational => 0x7F,
        }
    }

    /// The state of a heartbeat byte (bit 7 is node guarding's toggle and is ignored).
    pub fn from_byte(b: u8) -> Option<NodeState> {
        Some(match b & 0x7F {
            0x00 => NodeState::BootUp,
            0x04 => NodeState::Stopped,
            0x05 => NodeState::Operational,
            0x7F => NodeState::PreOperational,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            NodeState::BootUp => "boot-up",
            NodeState::Stopped => "stopped",
            NodeState::Operational => "operational",
            NodeState::PreOperational => "pre-operational",
        }
    }
}

fn std_id(id: u16) -> CanId {
    CanId::Standard(id & 0x7FF)
}

/// A classic frame on 11-bit `id` with at most 8 bytes of `data` (more is cut: no caller
/// here gives more). `None` never happens for those, but keeps the builders panic-free.
pub fn classic(id: u16, data: &[u8]) -> Option<Frame> {
    Frame::new(std_id(id), data.get(..8).unwrap_or(data)).ok()
}

/// `0x000 [cs, node]` (node 0: every node).
pub fn nmt_frame(cmd: NmtCommand, node: u8) -> Option<Frame> {
    classic(NMT_ID, &[cmd.specifier(), node])
}

/// `0x080`, no data.
pub fn sync_frame() -> Option<Frame> {
    classic(SYNC_ID, &[])
}

/// `0x700 + node [state]`.
pub fn heartbeat_frame(node: u8, state: NodeState) -> Option<Frame> {
    classic(HEARTBEAT_BASE + u16::from(node & 0x7F), &[state.byte()])
}

pub fn heartbeat_id(node: u8) -> CanId {
    std_id(HEARTBEAT_BASE + u16::from(node & 0x7F))
}

pub fn emcy_id(node: u8) -> CanId {
    std_id(EMCY_BASE + u16::from(node & 0x7F))
}

/// Decodes an NMT command frame: (command, node).
pub fn decode_nmt(f: &Frame) -> Option<(NmtCommand, u8)> {
    if f.id() != std_id(NMT_ID) || f.is_remote() {
        return None;
    }
    match f.data() {
        [cs, node] => Some((NmtCommand::from_specifier(*cs)?, *node)),
        _ => None,
    }
}
