//! The frames the robot sends: due streams sampled from the state (with noise, bias and
//! quantisation), the injected stream faults applied (drop, delay, freeze, invalid values,
//! counter and CRC errors), and the delayed frames released.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::devices::roles::FtRole;

use crate::can::{BusEvent, Frame};
use crate::joints::MAX_JOINTS;

use super::stream::{Source, beyond_range, dbc_bounds, invalid_value};
use super::{EARTH_FIELD_UT, InjectedFault, SimRobot, SimStream};

/// The IMU: its link, its mount point in the link frame (m) and its biases.
#[derive(Clone, Debug)]
pub(super) struct Imu {
    pub(super) link: usize,
    pub(super) pos_m: Vector3<f64>,
    pub(super) accel_bias: Vector3<f64>,
    pub(super) gyro_bias: Vector3<f64>,
}

/// The F/T sensor as the robot carries it: its pose in the tool frame (the frame forward
/// kinematics ends in, where contacts act), the tool's mass and centre of mass (sensor frame)
/// beyond it, and the sensor's own zero offset (bias), force in N and moment in N·m.
#[derive(Clone, Debug)]
pub(super) struct FtMount {
    pub(super) sensor_in_tool: Isometry3<f64>,
    pub(super) mass_kg: f64,
    pub(super) com_m: Vector3<f64>,
    pub(super) force_bias_n: Vector3<f64>,
    pub(super) torque_bias_nm: Vector3<f64>,
}

/// The largest bias drawn per force axis, N, and per moment axis, N·m, at noise scale 1
/// (a few per mille of a 300 N / 30 N·m sensor's range).
const FT_FORCE_BIAS_N: f64 = 2.0;
const FT_TORQUE_BIAS_NM: f64 = 0.1;

impl FtMount {
    /// No sensor: nothing mounted, no bias.
    pub(super) fn none() -> Self {
        Self {
            sensor_in_tool: Isometry3::identity(),
            mass_kg: 0.0,
            com_m: Vector3::zeros(),
            force_bias_n: Vector3::zeros(),
            torque_bias_nm: Vector3::zeros(),
        }
    }

    /// From `[ft]` (validated), with the bias drawn from `bias` (± its argument).
    pub(super) fn new(ft: &FtRole, bias: &mut impl FnMut(f64) -> f64) -> Self {
        let [x, y, z] = ft.sensor_xyz_m;
        let [r, p, yw] = ft.sensor_rpy_rad;
        let mut b3 = |a: f64| Vector3::new(bias(a), bias(a), bias(a));
        Self {
            sensor_in_tool: Isometry3::from_parts(
                Translation3::new(x, y, z),
                UnitQuaternion::from_euler_angles(r, p, yw),
            ),
            mass_kg: ft.tool_mass_kg,
            com_m: Vector3::from(ft.tool_com_m),
            force_bias_n: b3(FT_FORCE_BIAS_N),
            torque_bias_nm: b3(FT_TORQUE_BIAS_NM),
        }
    }
}

/// The signal values of one sample: (signal index, value); unused slots have index
/// `usize::MAX`.
type Samples = [(usize, f64); 6];

/// What the active faults do to one frame of a stream.
#[derive(Clone, Copy, Debug, Default)]
struct StreamFaults {
    drop: bool,
    delay: u64,
    freeze: bool,
    nan: bool,
    range: bool,
    counter: bool,
    crc: bool,
}

impl SimRobot {
    /// Hands `out` the frames due at `t` (`rel`: ns since the start): delayed frames whose
    /// time has come, then every stream that is due.
    pub(super) fn emit(&mut self, t: u64, rel: u64, out: &mut impl FnMut(BusEvent)) {
        let bus_off = self.active(rel, |k| *k == InjectedFault::BusOff);
        // Delayed frames whose time has come.
        let mut i = 0;
        while i < self.delayed.len() {
            if self.delayed[i].0 <= t {
                let (_, f) = self.delayed.swap_remove(i);
                if !bus_off {
                    self.stats.frames += 1;
                    out(BusEvent::Frame(f.with_timestamp(t)));
                }
            } else {
                i += 1;
            }
        }
        self.emit_replies(t, rel, bus_off, out);
        for si in 0..self.streams.len() {
            if self.streams[si].next_ns > rel {
                continue;
            }
            self.emit_stream(si, t, rel, bus_off, out);
        }
    }

    /// The profile drives' frames due by `t`, in order; those of a joint whose status stream
    /// is dropped (`drop:statusN`) are lost.
    fn emit_replies(&mut self, t: u64, rel: u64, bus_off: bool, out: &mut impl FnMut(BusEvent)) {
        let due = self.replies.iter().take_while(|r| r.0 <= t).count();
        for k in 0..due {
            let (_, j, f) = self.replies[k];
            let dropped = self.stream_faults(SimStream::Status(j), rel).drop;
            if !bus_off && !dropped {
                self.stats.frames += 1;
                out(BusEvent::Frame(f.with_timestamp(t)));
            }
        }
        self.replies.drain(..due);
    }

    /// One frame of the due stream `si`: sampled, faulted, then sent, delayed or lost.
    fn emit_stream(
        &mut self,
        si: usize,
        t: u64,
        rel: u64,
        bus_off: bool,
        out: &mut impl FnMut(BusEvent),
    ) {
        let st = &mut self.streams[si];
        st.next_ns = if st.next_ns + st.period_ns <= rel {
            rel + st.period_ns
        } else {
            st.next_ns + st.period_ns
        };
        let id = st.id;
        let sf = self.stream_faults(id, rel);
        if sf.drop {
            return;
        }
        self.sample(si, rel);
        let Some(mut frame) = self.build_faulted(si, &sf) else {
            self.stats.encode_errors += 1;
            return;
        };
        frame.set_timestamp(t);
        if sf.delay > 0 {
            if self.delayed.len() < 4096 {
                self.delayed.push((t + sf.delay, frame));
            } else {
                self.stats.delay_overflows += 1;
            }
        } else if !bus_off {
            self.stats.frames += 1;
            out(BusEvent::Frame(frame));
        }
    }

    /// The faults active at `rel` on stream `id`.
    fn stream_faults(&self, id: SimStream, rel: u64) -> StreamFaults {
        let mut sf = StreamFaults::default();
        for f in self
            .faults
            .iter()
            .filter(|f| f.active(rel) && f.stream() == Some(id))
        {
            match f.kind {
                InjectedFault::Drop(_) => sf.drop = true,
                InjectedFault::Delay(_, d) => sf.delay = sf.delay.max(d),
                InjectedFault::Freeze(_) => sf.freeze = true,
                InjectedFault::Nan(_) => sf.nan = true,
                InjectedFault::Range(_) => sf.range = true,
                InjectedFault::Counter(_) => sf.counter = true,
                InjectedFault::Crc(_) => sf.crc = true,
                _ => {}
            }
        }
        sf
    }

    /// Stream `si`'s frame from its sampled values, after freeze, invalid values and the
    /// alive counter; `None` when it cannot be encoded.
    fn build_faulted(&mut self, si: usize, sf: &StreamFaults) -> Option<Frame> {
        let st = &mut self.streams[si];
        if sf.freeze {
            match &st.frozen {
                Some(fz) => {
                    for &d in &st.data {
                        st.vals[d] = fz[d];
                    }
                }
                None => st.frozen = Some(st.vals.clone()),
            }
        } else {
            st.frozen = None;
        }
        let sigs = st.msg.signals();
        for &d in &st.data {
            if sf.nan {
                st.vals[d] = invalid_value(&sigs[d]);
            } else if sf.range {
                st.vals[d] = beyond_range(&sigs[d]);
            }
        }
        if let Some((a, modulus)) = st.alive {
            st.vals[a] = st.alive_val as f64;
            st.alive_val = (st.alive_val + if sf.counter { 2 } else { 1 }) % modulus;
        }
        st.build(sf.crc)
    }

    /// Fills the stream's values from the current state.
    fn sample(&mut self, si: usize, rel: u64) {
        let src = self.streams[si].src.clone();
        let mut set: Samples = [(usize::MAX, 0.0); 6];
        match src {
            Source::Encoder {
                j,
                counts,
                rad_per_count,
                offset,
                bits,
                gray,
            } => {
                // `slip:encoderN:COUNTS`: the count jumps and stays offset while active.
                let slip = self.slip_counts(j, rel);
                set[0] = (
                    counts,
                    self.encoder_raw(j, rad_per_count, offset.wrapping_add(slip), bits, gray),
                )
            }
            Source::Torque { j, torque, bias } => {
                set[0] = (torque, self.drives[j].tau_nm + bias + self.nrm(0.02));
            }
            Source::Status {
                j,
                state,
                fault,
                pos,
                vel,
                cur,
                temp,
            } => self.sample_status(&mut set, j, [state, fault, pos, vel, cur], temp),
            Source::Accel(xyz) => self.sample_imu(&mut set, xyz, true),
            // `stuck:gyro`: nothing sampled, so the frame repeats its last values.
            Source::Gyro(_) if self.active(rel, |k| *k == InjectedFault::StuckGyro) => {}
            Source::Gyro(xyz) => self.sample_imu(&mut set, xyz, false),
            Source::Mag(xyz) => self.sample_mag(&mut set, xyz),
            Source::FtForce(xyz) => self.sample_ft(&mut set, xyz, true),
            Source::FtTorque(xyz) => self.sample_ft(&mut set, xyz, false),
            Source::EStop { pressed, inv } => {
                let p = self.active(rel, |k| *k == InjectedFault::EStop);
                set[0] = (pressed, f64::from(u8::from(p)));
                if let Some(i) = inv {
                    set[1] = (i, f64::from(u8::from(!p)));
                }
            }
            Source::Distance { dist, speed, valid } => {
                set[0] = (dist, (self.human_m + self.nrm(0.002)).max(0.0));
                if let Some(s) = speed {
                    set[1] = (s, self.human_speed);
                }
                if let Some(v) = valid {
                    set[2] = (v, 1.0);
                }
            }
            Source::Heartbeat { state } => set[0] = (state, 5.0),
        }
        let st = &mut self.streams[si];
        let sigs = st.msg.signals();
        for (i, v) in set {
            if let (Some(slot), Some(s)) = (st.vals.get_mut(i), sigs.get(i)) {
                // A sensor saturates at the end of its range.
                let (lo, hi) = dbc_bounds(s);
                *slot = if v.is_nan() { 0.0 } else { v.clamp(lo, hi) };
            }
        }
    }

    /// Gaussian noise of σ `s` times the noise scale (0, and nothing drawn, with noise off).
    fn nrm(&mut self, s: f64) -> f64 {
        if self.noise > 0.0 {
            self.rng.normal(s * self.noise)
        } else {
            0.0
        }
    }

    /// The encoder's raw count of joint `j` (see the module docs), as the signal value.
    fn encoder_raw(&self, j: usize, rad_per_count: f64, offset: i64, bits: u32, gray: bool) -> f64 {
        let c = self.q[j] / rad_per_count;
        let c = if c.is_finite() {
            c.round().clamp(-9e18, 9e18) as i64
        } else {
            0
        };
        let mask = if bits >= 32 {
            u64::from(u32::MAX)
        } else {
            (1u64 << bits) - 1
        };
        let mut raw = (c.wrapping_add(offset) as u64) & mask;
        if gray {
            raw ^= raw >> 1;
        }
        raw as f64
    }

    /// Drive `j`'s status: state, fault, position, velocity, current and temperature.
    fn sample_status(&self, set: &mut Samples, j: usize, sigs: [usize; 5], temp: Option<usize>) {
        let [state, fault, pos, vel, cur] = sigs;
        let d = &self.drives[j];
        set[0] = (state, f64::from(d.state as u8));
        set[1] = (fault, f64::from(d.fault.number()));
        set[2] = (pos, self.q[j]);
        set[3] = (vel, self.qd[j]);
        set[4] = (
            cur,
            if d.nm_per_a != 0.0 {
                d.tau_nm / d.nm_per_a
            } else {
                0.0
            },
        );
        if let Some(t) = temp {
            set[5] = (t, 30.0);
        }
    }

    /// The accelerometer (`is_accel`) or the gyro: truth plus bias and noise.
    fn sample_imu(&mut self, set: &mut Samples, xyz: [usize; 3], is_accel: bool) {
        let noise = self.noise;
        if let Some((acc, gyro)) = self.imu_truth() {
            let (v, b, s) = match (is_accel, &self.imu) {
                (true, Some(i)) => (acc, i.accel_bias, 0.02),
                (false, Some(i)) => (gyro, i.gyro_bias, 0.002),
                _ => (Vector3::zeros(), Vector3::zeros(), 0.0),
            };
            for k in 0..3 {
                let e = if noise > 0.0 {
                    b[k] + self.rng.normal(s * noise)
                } else {
                    0.0
                };
                set[k] = (xyz[k], v[k] + e);
            }
        }
    }

    /// The magnetometer: [`EARTH_FIELD_UT`] in the IMU's link frame, plus noise.
    fn sample_mag(&mut self, set: &mut Samples, xyz: [usize; 3]) {
        let n = self.n;
        if let Some(imu) = &self.imu {
            let rot = self
                .model
                .link_pose(&self.q[..n], imu.link)
                .map(|p| p.rotation)
                .unwrap_or_else(|_| UnitQuaternion::identity());
            let m = rot.inverse() * EARTH_FIELD_UT;
            for k in 0..3 {
                set[k] = (xyz[k], m[k] + self.nrm(0.3));
            }
        }
    }

    /// The F/T sensor's force (`force`) or moment: what the tool exerts on it, in the sensor
    /// frame, plus its bias and noise.
    fn sample_ft(&mut self, set: &mut Samples, xyz: [usize; 3], force: bool) {
        let (f, m) = self.ft_truth();
        let (v, b, s) = if force {
            (f, self.ft.force_bias_n, 0.05)
        } else {
            (m, self.ft.torque_bias_nm, 0.002)
        };
        for k in 0..3 {
            let e = self.nrm(s);
            set[k] = (xyz[k], v[k] + b[k] + e);
        }
    }

    /// The wrench the tool side exerts on the F/T sensor, sensor frame, no bias or noise: the
    /// tool's weight m·g at its centre of mass and the environment's force `f_ext` at the tool
    /// point, their moments about the sensor's origin (statics, the tool at rest in the
    /// sensor's frame; its inertia is not modelled).
    pub(super) fn ft_truth(&self) -> (Vector3<f64>, Vector3<f64>) {
        let n = self.n;
        let tool = self
            .model
            .forward_kinematics(&self.q[..n])
            .unwrap_or_else(|_| Isometry3::identity());
        let sensor = tool * self.ft.sensor_in_tool;
        let r = sensor.rotation;
        let weight = self.gravity * self.ft.mass_kg;
        let to_tool = tool.translation.vector - sensor.translation.vector;
        let to_com = r * self.ft.com_m;
        let f = self.f_ext + weight;
        let m = to_tool.cross(&self.f_ext) + to_com.cross(&weight);
        (r.inverse() * f, r.inverse() * m)
    }

    /// The counts by which joint `j`'s encoder has slipped at `rel` (`slip:encoderN:COUNTS`).
    fn slip_counts(&self, j: usize, rel: u64) -> i64 {
        self.faults
            .iter()
            .filter(|f| f.active(rel))
            .map(|f| match f.kind {
                InjectedFault::Slip { joint, counts } if joint == j => counts,
                _ => 0,
            })
            .fold(0i64, i64::wrapping_add)
    }

    /// The IMU's specific force and angular velocity in the link frame (no noise), or `None`.
    pub(super) fn imu_truth(&self) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let imu = self.imu.as_ref()?;
        let n = self.n;
        let mut qdd = [0.0; MAX_JOINTS];
        self.model
            .forward_dynamics(
                &self.q[..n],
                &self.qd[..n],
                &self.tau_total[..n],
                &mut qdd[..n],
            )
            .ok()?;
        // Central differences along q(t ± h) = q ± q̇ h + q̈ h²/2: exact to O(h²) for the
        // acceleration of the mount point, which depends on (q, q̇, q̈) only.
        let h = 1e-4;
        let mut qp = [0.0; MAX_JOINTS];
        let mut qm = [0.0; MAX_JOINTS];
        for j in 0..n {
            qp[j] = self.q[j] + self.qd[j] * h + 0.5 * qdd[j] * h * h;
            qm[j] = self.q[j] - self.qd[j] * h + 0.5 * qdd[j] * h * h;
        }
        let pose = |q: &[f64]| -> Option<Isometry3<f64>> { self.model.link_pose(q, imu.link).ok() };
        let (p0, pp, pm) = (pose(&self.q[..n])?, pose(&qp[..n])?, pose(&qm[..n])?);
        let at = |p: &Isometry3<f64>| (p * Point3::from(imu.pos_m)).coords;
        let a = (at(&pp) - 2.0 * at(&p0) + at(&pm)) / (h * h);
        let w = (pp.rotation * pm.rotation.inverse()).scaled_axis() / (2.0 * h);
        let r_inv = p0.rotation.inverse();
        Some((r_inv * (a - self.gravity), r_inv * w))
    }
}
