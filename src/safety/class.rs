//! The fault classes, defined once: the table at the bottom of this file lists every class
//! with its stable snake_case name and its default stop category. The `fault_classes!`
//! macro turns that table into
//!
//! * the enum [`FaultClass`] (in table order: the discriminants index per-class arrays and
//!   bit masks), with [`FaultClass::ALL`], [`FaultClass::COUNT`],
//!   [`FaultClass::CONFIGURABLE`], [`FaultClass::name`], [`FaultClass::from_name`] and
//!   [`FaultClass::default_category`];
//! * [`Categories`], the `[categories]` table of [`super::SafetyParams`]: one field per
//!   configurable class, named by the class's name (so the TOML keys are the names), with its
//!   default.
//!
//! The names are written into recordings (`/safety/events`) and are the config keys: never
//! rename one. Serialised, a class is its name and a [`StopCategory`] its number (0, 1, 2).

use std::fmt;

use serde::de::{self, Deserializer, MapAccess, Unexpected, Visitor};
use serde::{Deserialize, Serialize, Serializer};

use super::StopCategory;
use super::config::SafetyError;

/// Expands the fault-class table (see the module docs). `configurable` classes get a field in
/// [`Categories`]; the `fixed` ones (the escalations) always stop with their category.
macro_rules! fault_classes {
    (
        $(#[$enum_meta:meta])*
        pub enum FaultClass;
        $(#[$categories_meta:meta])*
        pub struct Categories;
        configurable {
            $( $(#[$doc:meta])* $Class:ident => $key:ident = $default:ident, )*
        }
        fixed {
            $( $(#[$fixed_doc:meta])* $Fixed:ident => $fixed_key:ident = $fixed_cat:ident, )*
        }
    ) => {
        $(#[$enum_meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum FaultClass {
            $( $(#[$doc])* $Class, )*
            $( $(#[$fixed_doc])* $Fixed, )*
        }

        impl FaultClass {
            /// Number of classes.
            pub const COUNT: usize = Self::ALL.len();

            /// Every class, in discriminant order.
            pub const ALL: [FaultClass; [$(stringify!($key),)* $(stringify!($fixed_key),)*].len()] =
                [$(FaultClass::$Class,)* $(FaultClass::$Fixed,)*];

            /// The classes whose stop category is configured (a field of [`Categories`]), in
            /// discriminant order; the others are the escalations, always category 0.
            pub const CONFIGURABLE: [FaultClass; [$(stringify!($key),)*].len()] =
                [$(FaultClass::$Class,)*];

            const NAMES: [&'static str; Self::COUNT] =
                [$(stringify!($key),)* $(stringify!($fixed_key),)*];

            /// A short stable name (the config key for configurable classes; written into
            /// recordings).
            pub fn name(self) -> &'static str {
                match self {
                    $( FaultClass::$Class => stringify!($key), )*
                    $( FaultClass::$Fixed => stringify!($fixed_key), )*
                }
            }

            /// The class of a [`name`](Self::name).
            pub fn from_name(name: &str) -> Option<Self> {
                match name {
                    $( stringify!($key) => Some(FaultClass::$Class), )*
                    $( stringify!($fixed_key) => Some(FaultClass::$Fixed), )*
                    _ => None,
                }
            }

            /// The stop category when nothing is configured (for the escalations: always).
            pub fn default_category(self) -> StopCategory {
                match self {
                    $( FaultClass::$Class => StopCategory::$default, )*
                    $( FaultClass::$Fixed => StopCategory::$fixed_cat, )*
                }
            }
        }

        $(#[$categories_meta])*
        #[derive(Debug, Clone, PartialEq)]
        pub struct Categories {
            $( $(#[$doc])* pub $key: StopCategory, )*
        }

        impl Default for Categories {
            fn default() -> Self {
                Self {
                    $( $key: StopCategory::$default, )*
                }
            }
        }

        impl Categories {
            /// The TOML keys, in discriminant order.
            const KEYS: [&'static str; FaultClass::CONFIGURABLE.len()] = [$(stringify!($key),)*];

            /// The category of `class` (the fixed one for the escalations).
            pub fn get(&self, class: FaultClass) -> StopCategory {
                match class {
                    $( FaultClass::$Class => self.$key, )*
                    $( FaultClass::$Fixed => StopCategory::$fixed_cat, )*
                }
            }

            /// The field of the TOML key `key`.
            fn field_mut(&mut self, key: &str) -> Option<&mut StopCategory> {
                match key {
                    $( stringify!($key) => Some(&mut self.$key), )*
                    _ => None,
                }
            }
        }
    };
}

// The class bit masks are `u32`.
const _: () = assert!(FaultClass::COUNT <= u32::BITS as usize);

impl FaultClass {
    pub(crate) fn bit(self) -> u32 {
        1 << (self as u32)
    }
}

impl Serialize for FaultClass {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for FaultClass {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = FaultClass;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a fault class name")
            }
            fn visit_str<E: de::Error>(self, s: &str) -> Result<FaultClass, E> {
                FaultClass::from_name(s).ok_or_else(|| E::unknown_variant(s, &FaultClass::NAMES))
            }
        }
        d.deserialize_str(V)
    }
}

impl Serialize for StopCategory {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u8(self.number())
    }
}

impl<'de> Deserialize<'de> for StopCategory {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = i64::deserialize(d)?;
        stop_category(v).ok_or_else(|| {
            de::Error::invalid_value(Unexpected::Signed(v), &"a stop category (0, 1 or 2)")
        })
    }
}

fn stop_category(v: i64) -> Option<StopCategory> {
    u8::try_from(v).ok().and_then(StopCategory::from_number)
}

/// Like a derived `deny_unknown_fields, default` table, but a number that is not a stop
/// category is refused naming its key (`categories.<key>`, relative to `SafetyParams`).
impl<'de> Deserialize<'de> for Categories {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Categories;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a table of stop categories (0, 1 or 2) by fault class")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Categories, A::Error> {
                let mut out = Categories::default();
                while let Some(key) = map.next_key::<String>()? {
                    let Some(field) = out.field_mut(&key) else {
                        return Err(de::Error::unknown_field(&key, &Categories::KEYS));
                    };
                    let v: i64 = map.next_value()?;
                    *field = stop_category(v).ok_or_else(|| {
                        de::Error::custom(SafetyError::Invalid {
                            key: format!("categories.{key}"),
                            reason: format!("{v} is not a stop category (0, 1 or 2)"),
                        })
                    })?;
                }
                Ok(out)
            }
        }
        d.deserialize_struct("Categories", &Categories::KEYS, V)
    }
}

fault_classes! {
    /// What caused a stop (fixed set; the stop category of each is configured, except the two
    /// escalations, which are always 0).
    pub enum FaultClass;

    /// The stop category (0, 1 or 2) of each fault class. Defaults and their reasons:
    ///
    /// * `hard_position_limit` = 0: the restricted space is bounded by limits "which will not be
    ///   exceeded" (book §12.1); a joint already past its hard limit is not trusted to ramp.
    /// * `soft_position_limit`, `velocity_limit`, `acceleration_limit`, `torque_limit` = 1: the
    ///   drives still work, so a controlled ramp (SS1) stops sooner and with less stress than
    ///   coasting (an STO stop "can be slow", docs/ARCHITECTURE.md, "Facts we rely on"), then
    ///   power is removed.
    /// * `reduced_speed` = 1 (not 2): a person is near (book §11.1, 250 mm/s); this gateway is not
    ///   a safety-rated controller (docs/ARCHITECTURE.md, "Safety model"), so we do not rely on
    ///   holding under our own monitoring next to a person; after the ramp the drives' STO holds
    ///   the arm safe.
    /// * `separation` = 1: same reasoning for the SSM protective stop (book §12.3.3).
    /// * `contact_force`, `pfl`, `collision` = 1: after a contact a cat 0 stop lets the arm coast
    ///   or sag into the person, a cat 2 hold keeps pressing a clamped body part; a ramp and then
    ///   power off lets the trapped part be freed by hand (book §12.3.4).
    /// * `stale`, `frozen`, `non_finite`, `out_of_range`, `e2e`, `bus_error_passive`,
    ///   `tx_queue_full`, `loop_overrun` = 1: the command path still works, so ramp (stale input →
    ///   cat 1 or 2, docs/ARCHITECTURE.md, "Safety model"); if standstill cannot be confirmed
    ///   within the ramp bound the stop escalates to 0.
    /// * `plausibility` = 1: an encoder that disagrees with its drive is implausible input, and
    ///   implausible input stops in category 1 or 2 because the command path still works (the
    ///   drive reports the motion it makes; docs/ARCHITECTURE.md, "Safety model"), like
    ///   `frozen`. Standstill cannot be confirmed on that encoder, so the ramp ends disabled
    ///   (a category 2 hold would escalate to 0).
    /// * `never_received` = 0: the drives were never enabled on that data (fail-safe start).
    /// * `drive_fault`, `heartbeat` = 0: a faulted or silent drive cannot be trusted to follow
    ///   a ramp (ODrive disarms its axis on such errors, docs/ARCHITECTURE.md, "Facts we rely
    ///   on").
    /// * `bus_off` = 0: no ramp frame can be sent; the drive watchdogs take over.
    /// * `estop` = 1 (0 or 1 only; 2 is refused): IEC 60204-1 allows 0 or 1 by risk assessment;
    ///   a bounded SS1 ramp stops sooner than coasting and escalates to 0 if it overruns.
    pub struct Categories;

    // Class => stable name (config key, recorded) = default stop category.
    configurable {
        /// Joint beyond its hard position limit.
        HardPositionLimit => hard_position_limit = Cat0,
        /// Joint beyond its soft position limit.
        SoftPositionLimit => soft_position_limit = Cat1,
        /// Joint speed above its limit.
        VelocityLimit => velocity_limit = Cat1,
        /// Joint acceleration above its limit.
        AccelerationLimit => acceleration_limit = Cat1,
        /// Measured joint torque above its limit.
        TorqueLimit => torque_limit = Cat1,
        /// Tool speed above the reduced speed while a person is near (book §11.1).
        ReducedSpeed => reduced_speed = Cat1,
        /// F/T contact force above `contact_force_limit_n`.
        ContactForce => contact_force = Cat1,
        /// Contact force or pressure above the body-region limit (book Table 12.3).
        Pfl => pfl = Cat1,
        /// Separation below the protective separation distance S_p (SSM, book eq. 12.1).
        Separation => separation = Cat1,
        /// External torque above the collision threshold (book §12.2).
        Collision => collision = Cat1,
        /// A stream older than its bound.
        Stale => stale = Cat1,
        /// A stream never received.
        NeverReceived => never_received = Cat0,
        /// An encoder frozen while motion is commanded.
        Frozen => frozen = Cat1,
        /// NaN or infinite data.
        NonFinite => non_finite = Cat1,
        /// Physically implausible data.
        OutOfRange => out_of_range = Cat1,
        /// E2E check failed (CRC, alive counter, data ID).
        E2e => e2e = Cat1,
        /// A drive reported a fault.
        DriveFault => drive_fault = Cat0,
        /// A heartbeat is missing.
        Heartbeat => heartbeat = Cat0,
        /// A bus went error-passive.
        BusErrorPassive => bus_error_passive = Cat1,
        /// A bus went bus-off.
        BusOff => bus_off = Cat0,
        /// The TX queue is full.
        TxQueueFull => tx_queue_full = Cat1,
        /// The E-stop button (0 or 1 only).
        EStop => estop = Cat1,
        /// `overrun_count` consecutive control-loop overruns.
        LoopOverrun => loop_overrun = Cat1,
        /// An encoder that stands still while its drive reports motion: the two position
        /// sources of one joint disagree.
        Plausibility => plausibility = Cat1,
    }
    // The escalations: a stop that failed cannot be retried softly.
    fixed {
        /// A category 1 or 2 ramp did not reach standstill within `stop_ramp_ms` (→ 0).
        StopTimeout => stop_timeout = Cat0,
        /// A category 2 hold moved beyond `standstill_position_rad` (→ 0).
        StandstillLost => standstill_lost = Cat0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The names are recorded and are config keys: this list changes only by appending (a new
    /// configurable class at the end of the configurable ones).
    #[test]
    fn names_and_defaults_are_stable() {
        use StopCategory::{Cat0, Cat1};
        let golden = [
            ("hard_position_limit", Cat0),
            ("soft_position_limit", Cat1),
            ("velocity_limit", Cat1),
            ("acceleration_limit", Cat1),
            ("torque_limit", Cat1),
            ("reduced_speed", Cat1),
            ("contact_force", Cat1),
            ("pfl", Cat1),
            ("separation", Cat1),
            ("collision", Cat1),
            ("stale", Cat1),
            ("never_received", Cat0),
            ("frozen", Cat1),
            ("non_finite", Cat1),
            ("out_of_range", Cat1),
            ("e2e", Cat1),
            ("drive_fault", Cat0),
            ("heartbeat", Cat0),
            ("bus_error_passive", Cat1),
            ("bus_off", Cat0),
            ("tx_queue_full", Cat1),
            ("estop", Cat1),
            ("loop_overrun", Cat1),
            ("plausibility", Cat1),
            // The escalations come after the configurable classes.
            ("stop_timeout", Cat0),
            ("standstill_lost", Cat0),
        ];
        assert_eq!(FaultClass::COUNT, golden.len());
        assert_eq!(FaultClass::CONFIGURABLE.len(), 24);
        let defaults = Categories::default();
        for (i, (class, (name, cat))) in FaultClass::ALL.iter().zip(golden).enumerate() {
            assert_eq!(*class as usize, i, "{class:?}");
            assert_eq!(class.name(), name);
            assert_eq!(FaultClass::from_name(name), Some(*class));
            assert_eq!(class.default_category(), cat, "{class:?}");
            assert_eq!(defaults.get(*class), cat, "{class:?}");
        }
        assert_eq!(FaultClass::from_name("nope"), None);
        assert_eq!(
            &FaultClass::ALL[..FaultClass::CONFIGURABLE.len()],
            &FaultClass::CONFIGURABLE
        );
    }

    #[test]
    fn serde_uses_the_stable_names_and_numbers() {
        for class in FaultClass::ALL {
            let json = serde_json::to_string(&class).expect("serialises");
            assert_eq!(json, format!("\"{}\"", class.name()));
            let back: FaultClass = serde_json::from_str(&json).expect("parses");
            assert_eq!(back, class);
        }
        assert!(serde_json::from_str::<FaultClass>("\"EStop\"").is_err());
        for (cat, n) in [
            (StopCategory::Cat0, "0"),
            (StopCategory::Cat1, "1"),
            (StopCategory::Cat2, "2"),
        ] {
            assert_eq!(serde_json::to_string(&cat).expect("serialises"), n);
            assert_eq!(
                serde_json::from_str::<StopCategory>(n).expect("parses"),
                cat
            );
        }
        assert!(serde_json::from_str::<StopCategory>("3").is_err());
        assert!(serde_json::from_str::<StopCategory>("-1").is_err());
    }

    #[test]
    fn categories_are_keyed_by_name() {
        let c: Categories = toml::from_str("estop = 0\nfrozen = 2\n").expect("parses");
        assert_eq!(c.estop, StopCategory::Cat0);
        assert_eq!(c.get(FaultClass::Frozen), StopCategory::Cat2);
        assert_eq!(c.stale, StopCategory::Cat1);
        let e = toml::from_str::<Categories>("stop_timeout = 1\n")
            .expect_err("an escalation is not configurable")
            .to_string();
        assert!(e.contains("unknown field `stop_timeout`"), "{e}");
        let e = toml::from_str::<Categories>("e2e = \"1\"\n")
            .expect_err("a string is not a category")
            .to_string();
        assert!(e.contains("e2e"), "{e}");
    }
}
