//! ODrive CANSimple (docs/drives.md, "ODrive"): ODrive v3.6 on firmware 0.5.x, ODrive Pro /
//! S1 / Micro on firmware 0.6.x, chosen with `firmware = "0.5"` / `"0.6"`.
//!
//! - 11-bit ID = `node << 5 | cmd`, every value little-endian, positions in **motor turns**
//!   (the joint's position is `turns · 2π / gear_ratio`).
//! - Commands: Set_Input_Pos (0x0C: pos f32, vel_ff i16 × 0.001 rev/s, torque_ff i16 ×
//!   0.001 N·m) in position mode, where the ODrive closes its own position loop with its own
//!   gains, so `Motion`'s kp/kd cannot be carried ([`DriveCodec::ranges`] says kp, kd ∈ [0, 0]);
//!   or Set_Input_Torque (0x0E: f32 N·m) in torque mode (`control_mode = "torque"`), where the
//!   codec applies `Motion`'s law itself on the latest encoder estimate.
//! - Start-up: Set_Controller_Mode (0x0B), then it waits for a heartbeat (the node is there).
//! - Enable = Set_Axis_State (0x07) 8 CLOSED_LOOP_CONTROL, Disable = 1 IDLE, ClearFault =
//!   Clear_Errors (0x18), zero = Set_Absolute_Position (0x19, 0.6) / Set_Linear_Count (0x19,
//!   0.5).
//! - Feedback: the heartbeat (0x01, every 100 ms: axis error, axis state; the rest of its
//!   layout differs between 0.5 and 0.6) and Get_Encoder_Estimates (0x09: pos, vel f32),
//!   streamed at `feedback_rate_hz`; on 0.6 also Get_Torques (0x1C) when the operator streams it.
//! - The watchdog (`axis.config.watchdog_timeout`) cannot be set over CANSimple: the operator
//!   sets it with odrivetool ([`Watchdog::External`]).

use crate::can::{CanId, Frame};
use crate::devices::{DriveCtrl, DriveState};

use super::{
    CommandRanges, Decode, DriveCodec, Feedback, FrameShape, Motion, ProfileConfigError,
    ProfileError, ProfileRole, Setup, Traffic, Watchdog, finite,
};

mod setting;
mod sim;
#[cfg(test)]
use setting::FAULTS_05;
pub(crate) use setting::{Firmware, Mode, Setting, fault_of, ff_count, pair};
pub use sim::Sim;

pub(crate) const CMD_HEARTBEAT: u16 = 0x01;
pub(crate) const CMD_ESTOP: u16 = 0x02;
pub(crate) const CMD_SET_AXIS_STATE: u16 = 0x07;
pub(crate) const CMD_ENCODER_ESTIMATES: u16 = 0x09;
pub(crate) const CMD_SET_CONTROLLER_MODE: u16 = 0x0B;
pub(crate) const CMD_SET_INPUT_POS: u16 = 0x0C;
pub(crate) const CMD_SET_INPUT_TORQUE: u16 = 0x0E;
pub(crate) const CMD_CLEAR_ERRORS: u16 = 0x18;
/// Set_Absolute_Position (0.6, f32 rev) / Set_Linear_Count (0.5, i32 counts).
pub(crate) const CMD_SET_POSITION: u16 = 0x19;
/// Get_Torques (0.6 only; 0x1C is Get_ADC_Voltage on 0.5).
pub(crate) const CMD_GET_TORQUES: u16 = 0x1C;

pub(crate) const STATE_IDLE: u32 = 1;
pub(crate) const STATE_CLOSED_LOOP: u32 = 8;
/// The highest axis state either firmware defines (14 anticogging calibration, 0.6).
const STATE_MAX: u8 = 14;

pub(crate) const CONTROL_TORQUE: u32 = 1;
pub(crate) const CONTROL_POSITION: u32 = 3;
pub(crate) const INPUT_PASSTHROUGH: u32 = 1;

/// Set_Input_Pos's vel_ff and torque_ff unit (rev/s, N·m per count).
pub(crate) const FF_SCALE: f64 = 0.001;
/// The heartbeat period, ms (`heartbeat_rate_ms`, the firmware default).
pub(crate) const HEARTBEAT_MS: u64 = 100;

fn f32_at(d: &[u8], at: usize) -> Option<f32> {
    Some(f32::from_le_bytes(d.get(at..at + 4)?.try_into().ok()?))
}

/// The gateway side of one ODrive axis.
#[derive(Clone, Debug)]
pub struct Codec {
    s: Setting,
    /// Set_Controller_Mode has gone out.
    mode_sent: bool,
    /// The last heartbeat: axis error and state (`None` before the first).
    heartbeat: Option<(u32, u8)>,
    /// The last encoder estimate, joint rad and rad/s.
    estimate: Option<(f64, f64)>,
    /// The torque last commanded at the joint (feed-forward, or the law's output), N·m.
    torque_cmd: f64,
    /// Get_Torques' estimate at the joint, when the ODrive streams it (0.6).
    torque_est: Option<f64>,
}

impl Codec {
    pub fn new(role: &ProfileRole, fd: bool) -> Result<Codec, ProfileConfigError> {
        Ok(Codec {
            s: Setting::new(role, fd)?,
            mode_sent: false,
            heartbeat: None,
            estimate: None,
            torque_cmd: 0.0,
            torque_est: None,
        })
    }

    fn state_frame(&self, state: u32) -> Option<Frame> {
        self.s
            .frame(CMD_SET_AXIS_STATE, &pair(state.to_le_bytes(), [0; 4]))
    }

    fn feedback(&self) -> Decode {
        let (Some((error, state)), Some((q, qd))) = (self.heartbeat, self.estimate) else {
            return Decode::Kept;
        };
        let fault = fault_of(self.s.fw, error);
        let state = match (fault, u32::from(state)) {
            (Some(_), _) => DriveState::Fault,
            (None, STATE_CLOSED_LOOP) => DriveState::Enabled,
            _ => DriveState::Disabled,
        };
        Decode::Feedback(Feedback {
            state,
            fault,
            position_rad: q,
            velocity_rad_s: qd,
            // What the ODrive measures (Get_Torques); unknown (NaN) until it sent one: the
            // command would leave out its own position loop's torque.
            torque_nm: self.torque_est.unwrap_or(f64::NAN),
            temperature_c: None,
        })
    }

    fn decode_data(&mut self, cmd: u16, d: &[u8]) -> Decode {
        let Ok(d8) = <[u8; 8]>::try_from(d) else {
            return Decode::Bad(super::BadFrame::WrongLength {
                expected: 8,
                got: d.len(),
            });
        };
        let (a, b) = (f32_at(&d8, 0).unwrap_or(0.0), f32_at(&d8, 4).unwrap_or(0.0));
        match cmd {
            CMD_HEARTBEAT => {
                if d8[4] > STATE_MAX {
                    return Decode::Bad(super::BadFrame::InvalidValue);
                }
                let hb = Some((u32::from_le_bytes([d8[0], d8[1], d8[2], d8[3]]), d8[4]));
                let changed = hb != self.heartbeat;
                self.heartbeat = hb;
                // A change of state or error goes out at once; otherwise with the next estimate.
                if changed {
                    self.feedback()
                } else {
                    Decode::Kept
                }
            }
            CMD_ENCODER_ESTIMATES => {
                if !(a.is_finite() && b.is_finite()) {
                    return Decode::Bad(super::BadFrame::InvalidValue);
                }
                self.estimate = Some((self.s.rad(f64::from(a)), self.s.rad(f64::from(b))));
                self.feedback()
            }
            _ => {
                // Get_Torques: target, estimate (motor N·m).
                if !b.is_finite() {
                    return Decode::Bad(super::BadFrame::InvalidValue);
                }
                self.torque_est = Some(f64::from(b) * self.s.gear);
                Decode::Kept
            }
        }
    }

    /// The joint torque of `m` in torque mode: its law on the latest estimate (the
    /// feed-forward alone before the first one), within the torque range.
    fn law(&self, m: &Motion) -> f64 {
        let tau = match self.estimate {
            Some((q, qd)) => m.kp * (m.q_rad - q) + m.kd * (m.qd_rad_s - qd) + m.tau_nm,
            None => m.tau_nm,
        };
        tau.clamp(-self.s.t, self.s.t)
    }
}

impl DriveCodec for Codec {
    fn describe(&self) -> String {
        format!(
            "odrive {} fw {} node {:#04x}",
            self.s.model,
            self.s.fw.name(),
            self.s.node
        )
    }

    fn tx_ids(&self) -> Vec<CanId> {
        let cmd = match self.s.mode {
            Mode::Position => CMD_SET_INPUT_POS,
            Mode::Torque => CMD_SET_INPUT_TORQUE,
        };
        [
            CMD_SET_AXIS_STATE,
            CMD_SET_CONTROLLER_MODE,
            cmd,
            CMD_CLEAR_ERRORS,
            CMD_SET_POSITION,
        ]
        .map(|c| self.s.id(c))
        .to_vec()
    }

    fn rx_ids(&self) -> Vec<(CanId, u32)> {
        let mut v = vec![
            (self.s.id(CMD_HEARTBEAT), 0x7FF),
            (self.s.id(CMD_ENCODER_ESTIMATES), 0x7FF),
        ];
        if self.s.fw == Firmware::V06 {
            v.push((self.s.id(CMD_GET_TORQUES), 0x7FF));
        }
        v
    }

    fn configure(&mut self, out: &mut dyn FnMut(Frame)) {
        let control = match self.s.mode {
            Mode::Position => CONTROL_POSITION,
            Mode::Torque => CONTROL_TORQUE,
        };
        let data = pair(control.to_le_bytes(), INPUT_PASSTHROUGH.to_le_bytes());
        if let Some(f) = self.s.frame(CMD_SET_CONTROLLER_MODE, &data) {
            out(f);
            self.mode_sent = true;
        }
    }

    fn setup(&self) -> Setup {
        // Set_Controller_Mode is not acknowledged: it is done once sent, and the node is
        // there once a heartbeat came.
        if self.mode_sent && self.heartbeat.is_some() {
            Setup::Done
        } else {
            Setup::Pending
        }
    }

    fn command(&mut self, m: &Motion, out: &mut dyn FnMut(Frame)) -> Result<(), ProfileError> {
        finite(m)?;
        let s = &self.s;
        let (f, tau) = match s.mode {
            Mode::Position => {
                let pos = (s.turns(m.q_rad) as f32).to_le_bytes();
                let vel = ff_count(s.turns(m.qd_rad_s)).to_le_bytes();
                let tq = ff_count(m.tau_nm / s.gear).to_le_bytes();
                let data = pair(pos, [vel[0], vel[1], tq[0], tq[1]]);
                (Frame::new(s.id(CMD_SET_INPUT_POS), &data)?, m.tau_nm)
            }
            Mode::Torque => {
                let tau = self.law(m);
                let data = pair(((tau / s.gear) as f32).to_le_bytes(), [0; 4]);
                (Frame::new(s.id(CMD_SET_INPUT_TORQUE), &data)?, tau)
            }
        };
        self.torque_cmd = tau;
        out(f);
        Ok(())
    }

    fn control(&mut self, c: DriveCtrl, out: &mut dyn FnMut(Frame)) {
        let f = match c {
            DriveCtrl::Enable => self.state_frame(STATE_CLOSED_LOOP),
            DriveCtrl::Disable => self.state_frame(STATE_IDLE),
            DriveCtrl::ClearFault => match self.s.fw {
                Firmware::V05 => self.s.frame(CMD_CLEAR_ERRORS, &[]),
                // Identify = 0: do not blink the LED.
                Firmware::V06 => self.s.frame(CMD_CLEAR_ERRORS, &[0]),
            },
        };
        if let Some(f) = f {
            out(f);
        }
    }

    fn set_zero(&mut self, out: &mut dyn FnMut(Frame)) {
        let value = match self.s.fw {
            Firmware::V05 => 0i32.to_le_bytes(),
            Firmware::V06 => 0f32.to_le_bytes(),
        };
        if let Some(f) = self.s.frame(CMD_SET_POSITION, &pair(value, [0; 4])) {
            out(f);
        }
    }

    fn poll(&mut self, _out: &mut dyn FnMut(Frame)) {
        // The ODrive streams its heartbeat and encoder estimates.
    }

    fn decode(&mut self, f: &Frame) -> Decode {
        let CanId::Standard(id) = f.id() else {
            return Decode::NotMine;
        };
        let cmd = id & 0x1F;
        let mine = id >> 5 == self.s.node
            && (matches!(cmd, CMD_HEARTBEAT | CMD_ENCODER_ESTIMATES)
                || (cmd == CMD_GET_TORQUES && self.s.fw == Firmware::V06));
        if !mine || f.is_remote() {
            return Decode::NotMine;
        }
        self.decode_data(cmd, f.data())
    }

    fn ranges(&self) -> CommandRanges {
        let s = &self.s;
        CommandRanges {
            position_rad: (-s.p, s.p),
            velocity_rad_s: (-s.v, s.v),
            kp: (0.0, s.kp_max),
            kd: (0.0, s.kd_max),
            torque_nm: (-s.t, s.t),
        }
    }

    fn watchdog(&self) -> Watchdog {
        Watchdog::External {
            how: "CANSimple cannot set it: with odrivetool, axis0.config.watchdog_timeout = \
                  <watchdog_ms / 1000> (s), axis0.config.enable_watchdog = True, then \
                  save_configuration()",
        }
    }

    fn traffic(&self) -> Traffic {
        let shape = FrameShape {
            len: 8,
            extended: false,
            fd: false,
        };
        Traffic {
            per_cycle_tx: vec![shape],
            per_cycle_rx: Vec::new(),
            streamed_rx: vec![
                (shape, self.s.feedback_hz),
                (shape, 1000.0 / HEARTBEAT_MS as f64),
            ],
        }
    }

    fn clone_box(&self) -> Box<dyn DriveCodec> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests;
#[cfg(test)]
mod vectors;
