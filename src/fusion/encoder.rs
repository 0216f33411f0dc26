//! Joint state from encoders: counts → joint angle (rad) and a low-noise velocity (rad/s).
//!
//! Book references (ch. 7):
//! - §7.2.1 (7.1): the joint angle is the motor angle over the reduction ratio, θ = θm / kr.
//! - §7.2.3.1: absolute encoders, N bits, resolution 2π/2^N, usually Gray coded.
//! - §7.2.3.2 (7.7): incremental encoders, Δθ = 2π/n_c; quadrature (A/B at π/2) counted on every
//!   edge gives four times the resolution, 4·n_c counts per revolution. Hardware counters wrap and
//!   are unwrapped with modular arithmetic into an `i64`.
//! - §7.2.5: plain differencing of position is noisy, so velocity comes from a tracking observer
//!   ([`VelocityObserver`]).
//!
//! Everything here is pure: no I/O, no clock reads (the sample interval `dt_s` is passed in),
//! no allocation per update, no panic on any input.

mod config;
mod observer;
mod quadrature;

pub use config::{
    CountDirection, Decoding, EncoderConfig, EncoderConfigError, EncoderKind, EncoderParams, Turns,
};
pub use observer::{ObserverEvent, VelocityObserver};
pub use quadrature::{
    QuadStep, QuadratureDecoder, binary_to_gray, counter_delta, gray_to_binary, sign_extend,
};

use config::Sensor;

// ---------------------------------------------------------------------------------------------
// Joint encoder
// ---------------------------------------------------------------------------------------------

/// A rejected encoder sample. The encoder state is unchanged.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum EncoderError {
    /// The raw value has bits set above the counter or code width.
    #[error("raw encoder value {raw:#x} does not fit in {bits} bits")]
    RawOutOfRange {
        /// The value received.
        raw: u32,
        /// The configured width.
        bits: u8,
    },
    /// `dt_s` was NaN, infinite, zero or negative.
    #[error("sample interval dt_s = {dt_s} s is not finite and > 0")]
    InvalidDt {
        /// The value received.
        dt_s: f64,
    },
}

/// Joint position and velocity from one encoder sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EncoderState {
    /// Joint angle, rad (measured, not filtered).
    pub q_rad: f64,
    /// Joint velocity from the tracking observer, rad/s.
    pub qd_rad_s: f64,
    /// Unwrapped sensor counts (multi-turn), before the zero offset.
    pub counts: i64,
    /// False for an incremental encoder until [`JointEncoder::set_zero_here`] or
    /// [`JointEncoder::set_zero_offset_counts`] is called (unhomed until the reference slot is
    /// found, book §7.2.3.2).
    pub homed: bool,
    /// What the velocity observer did on this sample.
    pub velocity_event: ObserverEvent,
}

/// Encoder → joint state, for one joint.
#[derive(Clone, Debug)]
pub struct JointEncoder {
    params: EncoderParams,
    last_raw: Option<u32>,
    track_counts: i64,
    homed: bool,
    observer: VelocityObserver,
}

impl JointEncoder {
    /// Validates `config` and builds the encoder.
    pub fn new(config: &EncoderConfig) -> Result<Self, EncoderConfigError> {
        Ok(Self::from_params(config.validate()?))
    }

    /// Builds the encoder from already validated parameters.
    pub fn from_params(params: EncoderParams) -> Self {
        Self {
            params,
            last_raw: None,
            track_counts: 0,
            homed: matches!(params.sensor, Sensor::Absolute { .. }),
            observer: VelocityObserver::new(params.bandwidth_hz, params.max_dt_s),
        }
    }

    /// The validated parameters.
    pub fn params(&self) -> &EncoderParams {
        &self.params
    }

    /// Sets the zero to the current position (e.g. at the index pulse, §7.2.3.2) and marks the
    /// encoder homed. The velocity observer is reset, since the position jumps.
    pub fn set_zero_here(&mut self) {
        let offset = match self.params.sensor {
            Sensor::Absolute {
                turns: Turns::Single,
                ..
            } => self.last_position_code(),
            _ => self.track_counts,
        };
        self.set_zero_offset_counts(offset);
    }

    /// Sets the raw count at which the joint angle is zero and marks the encoder homed.
    pub fn set_zero_offset_counts(&mut self, counts: i64) {
        self.params.zero_offset_counts = counts;
        self.homed = true;
        self.observer.reset();
    }

    fn last_position_code(&self) -> i64 {
        match (self.params.sensor, self.last_raw) {
            (Sensor::Absolute { gray: true, .. }, Some(raw)) => i64::from(gray_to_binary(raw)),
            (_, Some(raw)) => i64::from(raw),
            (_, None) => 0,
        }
    }

    /// Feeds one raw reading (counter value or absolute code, in the low bits of `raw`) taken
    /// `dt_s` after the previous one (`dt_s` is ignored on the very first sample but must still
    /// be finite and > 0). A signed hardware counter is passed as its bit pattern
    /// (`i16 as u16 as u32`).
    pub fn update(&mut self, raw: u32, dt_s: f64) -> Result<EncoderState, EncoderError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(EncoderError::InvalidDt { dt_s });
        }
        let bits = match self.params.sensor {
            Sensor::Incremental { counter_bits } => counter_bits,
            Sensor::Absolute { bits, .. } => bits,
        };
        if bits < 32 && raw >> bits != 0 {
            return Err(EncoderError::RawOutOfRange { raw, bits });
        }
        // The shaft position as a count in the sensor's own width.
        let code = match self.params.sensor {
            Sensor::Absolute { gray: true, .. } => gray_to_binary(raw),
            _ => raw,
        };
        let prev_code = self.last_raw.map(|r| match self.params.sensor {
            Sensor::Absolute { gray: true, .. } => gray_to_binary(r),
            _ => r,
        });
        self.track_counts = match (prev_code, self.params.sensor) {
            // First incremental sample: take the counter as a signed value.
            (None, Sensor::Incremental { counter_bits }) => sign_extend(code, counter_bits),
            // First absolute sample: turn 0.
            (None, Sensor::Absolute { .. }) => i64::from(code),
            (Some(prev), _) => self
                .track_counts
                .saturating_add(counter_delta(prev, code, bits)),
        };
        self.last_raw = Some(raw);

        let rel_counts = match self.params.sensor {
            // Single turn: wrap (code − offset) into [−2^(N−1), 2^(N−1)), i.e. [−π, π).
            Sensor::Absolute {
                turns: Turns::Single,
                bits,
                ..
            } => sign_extend(
                code.wrapping_sub(self.params.zero_offset_counts as u32),
                bits,
            ),
            _ => self
                .track_counts
                .saturating_sub(self.params.zero_offset_counts),
        };
        let q_rad = rel_counts as f64 * self.params.rad_per_count;
        // The observer runs on the unwrapped track so that a single-turn wrap is no velocity spike.
        let track_rad = self
            .track_counts
            .saturating_sub(self.params.zero_offset_counts) as f64
            * self.params.rad_per_count;
        let (qd_rad_s, velocity_event) = self.observer.update(track_rad, dt_s);
        Ok(EncoderState {
            q_rad,
            qd_rad_s,
            counts: self.track_counts,
            homed: self.homed,
            velocity_event,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::TAU;

    fn incremental(lines: u32, bits: u8, kr: f64) -> EncoderConfig {
        EncoderConfig {
            kind: EncoderKind::Incremental,
            lines_per_rev: Some(lines),
            decoding: Some(Decoding::X4),
            counter_bits: Some(bits),
            bits: None,
            gray: false,
            turns: None,
            gear_ratio: kr,
            direction: CountDirection::Normal,
            zero_offset_counts: 0,
            velocity_bandwidth_hz: 20.0,
            velocity_max_dt_s: 0.1,
        }
    }

    fn absolute(bits: u8, gray: bool, turns: Turns) -> EncoderConfig {
        EncoderConfig {
            kind: EncoderKind::Absolute,
            lines_per_rev: None,
            counter_bits: None,
            decoding: None,
            bits: Some(bits),
            gray,
            turns: Some(turns),
            ..incremental(1, 8, 1.0)
        }
    }

    /// Tiny deterministic PRNG for test noise (xorshift64*), uniform in [0, 1).
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn gray_roundtrip_and_single_bit_steps_exhaustive_to_16_bits() {
        for width in 1..=16u32 {
            let n = 1u32 << width;
            for b in 0..n {
                let g = binary_to_gray(b);
                assert!(g < n, "gray code stays within {width} bits");
                assert_eq!(gray_to_binary(g), b);
                // §7.2.3.1: consecutive values differ in one bit, including the wrap n−1 → 0.
                let next = binary_to_gray((b + 1) % n);
                assert_eq!((g ^ next).count_ones(), 1, "width {width}, b {b}");
            }
        }
    }

    proptest! {
        #[test]
        fn gray_roundtrip_32_bit(b in any::<u32>()) {
            prop_assert_eq!(gray_to_binary(binary_to_gray(b)), b);
            prop_assert_eq!(binary_to_gray(gray_to_binary(b)), b);
        }

        /// Unwrapping a counter of every width recovers an arbitrary walk exactly, as long as
        /// each step is under half the range.
        #[test]
        fn counter_unwrap_recovers_walk(
            bits in prop::sample::select(vec![8u8, 16, 32]),
            start in any::<i64>().prop_map(|s| s >> 4),
            steps in prop::collection::vec(any::<i32>(), 1..200),
        ) {
            let half = 1i64 << (bits - 1);
            let mask = if bits == 32 { u32::MAX as u64 } else { (1u64 << bits) - 1 };
            let mut truth = start;
            let mut acc = start;
            let mut prev = (truth as u64 & mask) as u32;
            for s in steps {
                let step = i64::from(s) % half; // |step| < half
                truth += step;
                let now = (truth as u64 & mask) as u32;
                acc += counter_delta(prev, now, bits);
                prev = now;
                prop_assert_eq!(acc, truth);
            }
        }

        /// A joint encoder on any counter width follows an arbitrary multi-turn walk: counts are
        /// exact and q = counts·2π/(4·n_c·kr) with the configured sign.
        #[test]
        fn joint_encoder_tracks_walk_on_all_widths(
            bits in prop::sample::select(vec![8u8, 16, 32]),
            lines in 1u32..5000,
            kr in prop::sample::select(vec![1.0, -1.0, 50.0, 160.0, 0.5]),
            reversed in any::<bool>(),
            steps in prop::collection::vec(-100_000i64..100_000, 1..100),
        ) {
            let mut cfg = incremental(lines, bits, kr);
            if reversed { cfg.direction = CountDirection::Reversed; }
            let mut enc = JointEncoder::new(&cfg).expect("valid");
            let half = 1i64 << (bits - 1);
            let mask = if bits == 32 { u32::MAX as u64 } else { (1u64 << bits) - 1 };
            let mut truth: i64 = 0;
            enc.update(0, 1e-3).expect("ok");
            for s in steps {
                truth += s % half;
                let st = enc.update((truth as u64 & mask) as u32, 1e-3).expect("ok");
                prop_assert_eq!(st.counts, truth);
                let sign = if reversed { -1.0 } else { 1.0 };
                let q = sign * truth as f64 * TAU / (4.0 * f64::from(lines) * kr);
                prop_assert!((st.q_rad - q).abs() <= 1e-12 * q.abs().max(1.0));
            }
        }

        /// No input makes the encoder panic; bad input is an error and leaves the state alone.
        #[test]
        fn encoder_never_panics(raws in prop::collection::vec(any::<u32>(), 1..50),
                                dts in prop::collection::vec(any::<f64>(), 50)) {
            let mut enc = JointEncoder::new(&incremental(1000, 16, 50.0)).expect("valid");
            for (raw, dt) in raws.iter().zip(dts.iter()) {
                match enc.update(*raw, *dt) {
                    Ok(s) => { prop_assert!(s.q_rad.is_finite()); prop_assert!(s.qd_rad_s.is_finite()); }
                    Err(EncoderError::InvalidDt { .. }) => prop_assert!(!(dt.is_finite() && *dt > 0.0)),
                    Err(EncoderError::RawOutOfRange { raw, .. }) => prop_assert!(raw > 0xFFFF),
                }
            }
        }
    }

    #[test]
    fn counter_delta_wraps_both_ways() {
        assert_eq!(counter_delta(250, 3, 8), 9);
        assert_eq!(counter_delta(3, 250, 8), -9);
        assert_eq!(counter_delta(65_530, 4, 16), 10);
        assert_eq!(counter_delta(4, 65_530, 16), -10);
        assert_eq!(counter_delta(u32::MAX - 1, 2, 32), 4);
        assert_eq!(counter_delta(2, u32::MAX - 1, 32), -4);
        assert_eq!(counter_delta(0, 127, 8), 127);
        assert_eq!(counter_delta(0, 128, 8), -128); // half range is ambiguous; aliases negative
    }

    #[test]
    fn quadrature_decoder_counts_x4_and_flags_illegal() {
        // One full line forward is four states: 00 → 01 → 11 → 10 → 00.
        let seq = [(false, false), (false, true), (true, true), (true, false)];
        let mut d = QuadratureDecoder::new();
        for _ in 0..10 {
            for &(a, b) in &seq {
                d.update(a, b);
            }
        }
        d.update(false, false);
        assert_eq!(d.count, 40); // 10 lines × 4
        for _ in 0..3 {
            for &(a, b) in seq.iter().rev() {
                d.update(a, b);
            }
        }
        assert_eq!(d.count, 40 - 12);
        // 00 → 11 skips a state.
        d.update(false, false);
        assert_eq!(d.update(true, true), QuadStep::Illegal);
        assert_eq!(d.illegal_transitions, 1);
    }

    #[test]
    fn book_resolution_vectors() {
        // §7.2.3.2 example: n_c = 1000, ×4, kr = 100 → joint resolution 1.5708e−5 rad.
        let p = incremental(1000, 32, 100.0).validate().expect("valid");
        assert_eq!(p.counts_per_rev(), 4000);
        assert!((p.rad_per_count() - 1.5708e-5).abs() < 1e-9);
        // §7.2.3.1: 12 bits → 4096 states, 1.53398e−3 rad.
        let p = absolute(12, false, Turns::Counted)
            .validate()
            .expect("valid");
        assert_eq!(p.counts_per_rev(), 4096);
        assert!((p.rad_per_count() - 1.53398e-3).abs() < 1e-8);
    }

    #[test]
    fn incremental_multi_turn_through_8_bit_wrap_with_gear_and_direction() {
        // 64 lines ×4 = 256 counts per motor turn: an 8-bit counter wraps once per turn.
        let mut cfg = incremental(64, 8, 10.0);
        cfg.direction = CountDirection::Reversed;
        let mut enc = JointEncoder::new(&cfg).expect("valid");
        let mut truth: i64 = 0;
        let mut s = enc.update(0, 1e-3).expect("ok");
        assert!(!s.homed);
        for _ in 0..(25 * 256 / 100) {
            truth += 100; // < 128 per sample
            s = enc.update((truth & 0xFF) as u32, 1e-3).expect("ok");
        }
        assert_eq!(s.counts, truth);
        // θ = θm / kr (7.1), reversed: 25 motor turns → −2.5 joint turns (up to the last step).
        let expect = -(truth as f64) / 256.0 * TAU / 10.0;
        assert!((s.q_rad - expect).abs() < 1e-12);
        enc.set_zero_here();
        let s = enc.update((truth & 0xFF) as u32, 1e-3).expect("ok");
        assert!(s.homed);
        assert_eq!(s.q_rad, 0.0);
        // Out-of-range raw is an error.
        assert_eq!(
            enc.update(256, 1e-3),
            Err(EncoderError::RawOutOfRange { raw: 256, bits: 8 })
        );
    }

    #[test]
    fn absolute_gray_single_and_counted_turns() {
        // 10-bit Gray single-turn, joint side, offset 1000: code for 20 → +44 counts → wraps ok.
        let mut cfg = absolute(10, true, Turns::Single);
        cfg.zero_offset_counts = 1000;
        let mut enc = JointEncoder::new(&cfg).expect("valid");
        let s = enc.update(binary_to_gray(20), 1e-3).expect("ok");
        assert!(s.homed);
        assert!((s.q_rad - 44.0 * TAU / 1024.0).abs() < 1e-12);
        let s = enc.update(binary_to_gray(1000), 1e-3).expect("ok");
        assert_eq!(s.q_rad, 0.0);
        // Counted turns follow through the code wrap.
        let mut enc = JointEncoder::new(&absolute(10, true, Turns::Counted)).expect("valid");
        let mut pos: i64 = 1000;
        enc.update(binary_to_gray(pos as u32), 1e-3).expect("ok");
        for _ in 0..100 {
            pos += 300;
            enc.update(binary_to_gray((pos & 1023) as u32), 1e-3)
                .expect("ok");
        }
        for _ in 0..250 {
            pos -= 511;
            let s = enc
                .update(binary_to_gray((pos & 1023) as u32), 1e-3)
                .expect("ok");
            assert_eq!(s.counts, pos);
        }
    }

    #[test]
    fn validation_names_the_field() {
        let field = |c: EncoderConfig| c.validate().err().map(|e| e.field);
        assert_eq!(field(incremental(0, 16, 1.0)), Some("lines_per_rev"));
        assert_eq!(field(incremental(10, 12, 1.0)), Some("counter_bits"));
        assert_eq!(field(incremental(10, 16, 0.0)), Some("gear_ratio"));
        assert_eq!(field(incremental(10, 16, f64::NAN)), Some("gear_ratio"));
        assert_eq!(
            field(incremental(10, 16, f64::INFINITY)),
            Some("gear_ratio")
        );
        assert_eq!(
            field(EncoderConfig {
                velocity_bandwidth_hz: -1.0,
                ..incremental(10, 16, 1.0)
            }),
            Some("velocity_bandwidth_hz")
        );
        assert_eq!(
            field(EncoderConfig {
                velocity_max_dt_s: f64::NAN,
                ..incremental(10, 16, 1.0)
            }),
            Some("velocity_max_dt_s")
        );
        assert_eq!(field(absolute(0, false, Turns::Counted)), Some("bits"));
        assert_eq!(field(absolute(33, false, Turns::Counted)), Some("bits"));
        assert_eq!(
            field(EncoderConfig {
                gear_ratio: 50.0,
                ..absolute(12, false, Turns::Single)
            }),
            Some("turns")
        );
        assert_eq!(
            field(EncoderConfig {
                gray: true,
                ..incremental(10, 16, 1.0)
            }),
            Some("gray")
        );
        assert_eq!(field(incremental(10, 16, 1e-9)), Some("gear_ratio"));
        assert_eq!(
            field(EncoderConfig {
                gear_ratio: f64::NAN,
                ..absolute(12, false, Turns::Single)
            }),
            Some("gear_ratio")
        );
        assert_eq!(
            field(EncoderConfig {
                decoding: Some(Decoding::X2),
                ..absolute(12, false, Turns::Counted)
            }),
            Some("decoding")
        );
        assert!(incremental(10, 16, -3.0).validate().is_ok());
    }

    #[test]
    fn config_from_toml_denies_unknown_fields() {
        let ok: EncoderConfig = toml::from_str(
            "kind = \"incremental\"\nlines_per_rev = 1000\ncounter_bits = 16\ngear_ratio = 100.0\ndirection = \"normal\"\n",
        )
        .expect("parses");
        assert_eq!(ok.decoding, None);
        assert_eq!(
            ok.validate().expect("valid").counts_per_rev(),
            4000,
            "×4 by default"
        );
        assert!(ok.validate().is_ok());
        let bad = toml::from_str::<EncoderConfig>(
            "kind = \"absolute\"\nbits = 12\ngear_ratio = 1.0\ndirection = \"normal\"\nzero_ofset_counts = 3\n",
        );
        let msg = bad.err().map(|e| e.to_string()).unwrap_or_default();
        assert!(msg.contains("zero_ofset_counts"), "{msg}");
    }

    #[test]
    fn observer_converges_to_constant_velocity() {
        let mut obs = VelocityObserver::new(20.0, 0.1);
        let v = 1.7;
        let mut qd = 0.0;
        for k in 0..1000 {
            qd = obs.update(v * k as f64 * 1e-3, 1e-3).0;
        }
        assert!((qd - v).abs() < 1e-9, "qd {qd}");
    }

    #[test]
    fn observer_follows_ramp_with_bounded_lag_under_irregular_dt() {
        let bw = 20.0;
        let omega_n = TAU * bw;
        let a = 5.0; // rad/s², velocity ramps
        let mut obs = VelocityObserver::new(bw, 0.1);
        let mut rng = Rng(7);
        let mut t = 0.0;
        let mut max_lag_late: f64 = 0.0;
        obs.update(0.0, 1e-3);
        while t < 2.0 {
            let dt = 0.5e-3 + 1.5e-3 * rng.next(); // jittery 0.5-2 ms
            t += dt;
            let (qd, ev) = obs.update(0.5 * a * t * t, dt);
            assert_eq!(ev, ObserverEvent::Tracked);
            if t > 0.5 {
                max_lag_late = max_lag_late.max((a * t - qd).abs());
            }
        }
        // Continuous type-2 loop, ζ = 1: velocity lag 2a/ω_n ≈ 0.0796 rad/s.
        eprintln!(
            "ramp velocity lag {max_lag_late:.4} rad/s, 2a/ω_n = {:.4}",
            2.0 * a / omega_n
        );
        assert!(max_lag_late < 1.2 * 2.0 * a / omega_n, "lag {max_lag_late}");
        assert!(max_lag_late > 0.8 * 2.0 * a / omega_n, "lag {max_lag_late}");
    }

    #[test]
    fn observer_is_much_quieter_than_differencing_on_quantised_input() {
        // 1000 lines ×4 = 4000 counts/rev, joint side; 1 kHz with ±20 % timing jitter the
        // estimator knows about. Differencing quantum Δθ/T_s ≈ 1.57 rad/s (§7.2.5: differencing
        // is noisy).
        let mut enc = JointEncoder::new(&incremental(1000, 16, 1.0)).expect("valid");
        let cpr = 4000.0;
        let v = 0.73; // rad/s
        let mut rng = Rng(42);
        let (mut t, mut prev_q) = (0.0, 0.0);
        let (mut se_obs, mut se_diff, mut n) = (0.0, 0.0, 0);
        for k in 0..5000 {
            let dt = 1e-3 * (0.8 + 0.4 * rng.next());
            t += dt;
            let counts = (v * t / TAU * cpr).floor() as i64;
            let s = enc.update((counts & 0xFFFF) as u32, dt).expect("ok");
            let diff = (s.q_rad - prev_q) / dt;
            prev_q = s.q_rad;
            if k > 1000 {
                se_obs += (s.qd_rad_s - v).powi(2);
                se_diff += (diff - v).powi(2);
                n += 1;
            }
        }
        let rms_obs = (se_obs / n as f64).sqrt();
        let rms_diff = (se_diff / n as f64).sqrt();
        let ratio = rms_diff / rms_obs;
        eprintln!(
            "velocity RMS error: differencing {rms_diff:.4} rad/s, observer {rms_obs:.4} rad/s, ratio {ratio:.1}"
        );
        assert!(ratio > 10.0, "noise reduction ratio only {ratio}");
    }

    #[test]
    fn long_gap_reinitialises_and_does_not_blow_up() {
        let mut enc = JointEncoder::new(&incremental(1000, 32, 1.0)).expect("valid");
        let v = 2.0;
        let cpr = 4000.0;
        let c = |t: f64| ((v * t / TAU * cpr).round() as i64 as u64 & 0xFFFF_FFFF) as u32;
        let mut t = 0.0;
        for _ in 0..500 {
            t += 1e-3;
            enc.update(c(t), 1e-3).expect("ok");
        }
        // 3 s without samples (motion continues), then normal sampling again.
        t += 3.0;
        let s = enc.update(c(t), 3.0).expect("ok");
        assert_eq!(s.velocity_event, ObserverEvent::Reinitialised);
        assert!(
            (s.qd_rad_s - v).abs() < 0.01,
            "mean velocity over the gap: {}",
            s.qd_rad_s
        );
        for _ in 0..300 {
            t += 1e-3;
            let s = enc.update(c(t), 1e-3).expect("ok");
            assert!((s.qd_rad_s - v).abs() < 0.5, "{}", s.qd_rad_s);
        }
        assert_eq!(
            enc.update(c(t), 0.0),
            Err(EncoderError::InvalidDt { dt_s: 0.0 })
        );
        assert!(matches!(
            enc.update(c(t), f64::NAN),
            Err(EncoderError::InvalidDt { .. })
        ));
    }
}
