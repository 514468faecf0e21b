//! The one parameter set of the simulated robot: geometry, masses, actuator
//! forces, ground contact and solver settings, with the paper's values as
//! defaults (Table 1, section 2). Any subset can be overridden from a TOML
//! file whose tables and keys mirror these structs; unknown keys and
//! out-of-range values are refused.

use serde::{Deserialize, Serialize};

/// Every parameter of the simulated robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct RobotParams {
    pub geometry: Geometry,
    pub mass: Masses,
    pub actuator: ActuatorParams,
    pub contact: ContactParams,
    pub solver: SolverParams,
}

/// Sizes, in metres. Sections are triangles in the y-z plane, in a row along x.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Geometry {
    /// Outer width of a section across its two ground feet (Table 1: 724 mm).
    pub section_width_m: f64,
    /// Outer height of a section from the ground to the top of its upper foot (Table 1: 635 mm).
    pub section_height_m: f64,
    /// Distance along x between neighbouring sections with all pistons
    /// contracted; with the foot radius it makes the 724 mm overall length.
    pub section_spacing_m: f64,
    /// Radius of the spherical feet.
    pub foot_radius_m: f64,
    /// Length of the rigid legs from the frame corner to the foot centre.
    pub leg_length_m: f64,
    /// Radius of the frame tubes and legs (capsules).
    pub frame_tube_radius_m: f64,
    /// Radius of the anchor pairs near the section's corners (edge sections).
    pub corner_anchor_radius_m: f64,
    /// Radius of the anchor pairs towards the section's edges (centre section).
    pub edge_anchor_radius_m: f64,
    /// Half the angle between the two anchors of a pair, radians.
    pub anchor_pair_half_angle_rad: f64,
    /// Radius of the actuator rods (capsules).
    pub rod_radius_m: f64,
    /// Radius of the red marker ball on the upper front foot.
    pub marker_radius_m: f64,
    /// Radius of the centre section's spring-suspended payload (drawn and massed as a sphere).
    pub payload_radius_m: f64,
}

impl Default for Geometry {
    fn default() -> Self {
        Geometry {
            section_width_m: 0.724,
            section_height_m: 0.635,
            section_spacing_m: 0.342,
            foot_radius_m: 0.02,
            leg_length_m: 0.05,
            frame_tube_radius_m: 0.01,
            corner_anchor_radius_m: 0.30,
            edge_anchor_radius_m: 0.18,
            anchor_pair_half_angle_rad: 10f64.to_radians(),
            rod_radius_m: 0.012,
            marker_radius_m: 0.025,
            payload_radius_m: 0.08,
        }
    }
}

/// Masses, in kilograms.
///
/// Table 1 lists centre section 5.988 kg, edge section 2.316 kg, actuator
/// 0.111 kg and a total of 8.97 kg. Read per part those do not add up
/// (5.988 + 2 x 2.316 + 12 x 0.111 = 11.952 kg); the only reading under which
/// the table's parts make its total is that the edge figure covers both edge
/// sections and the actuator figure a pair of actuators:
/// 5.988 + 2.316 + 12 x 0.0555 = 8.97 kg. That is our default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Masses {
    /// Centre section including the payload (Table 1).
    pub center_section_kg: f64,
    /// Of the centre section's mass, the spring-suspended payload at its centre (Table 1).
    pub payload_kg: f64,
    /// Each of the front and back sections.
    pub edge_section_kg: f64,
    /// Each actuator; its two rods have half each.
    pub actuator_kg: f64,
}

impl Default for Masses {
    fn default() -> Self {
        Masses {
            center_section_kg: 5.988,
            payload_kg: 2.064,
            edge_section_kg: 2.316 / 2.0,
            actuator_kg: 0.111 / 2.0,
        }
    }
}

/// The pneumatic actuators (Table 1, section 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActuatorParams {
    /// Force pushing the rods apart, valve pair (1, 0): advance stroke at 6 bar.
    pub push_force_n: f64,
    /// Force pulling the rods together, valve pair (0, 1): return stroke at 6 bar.
    pub pull_force_n: f64,
    /// Stroke, enforced by end stops at 0 and this extension.
    pub stroke_m: f64,
    /// Highest piston speed the air flow allows while pushing (and while
    /// pulling, unless `pull_speed_m_per_s` says otherwise).
    pub max_speed_m_per_s: f64,
    /// Highest piston speed while pulling, where a real cylinder's return
    /// flow differs from its advance; unset: `max_speed_m_per_s`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pull_speed_m_per_s: Option<f64>,
    /// Time from a valve word to the air moving the pistons (a real
    /// valve's opening delay); a physics substep the new word reaches
    /// part of the way through is stepped in two, so that it is
    /// continuous; 0: at once, as the model has always had it.
    #[serde(skip_serializing_if = "is_zero")]
    pub valve_delay_s: f64,
    /// Largest force a locked actuator, valve pair (1, 1), holds its extension against.
    pub lock_max_force_n: f64,
    /// Stiffness of the lock's hold (trapped air).
    pub lock_stiffness_n_per_m: f64,
    /// Damping of the lock's hold.
    pub lock_damping_n_s_per_m: f64,
    /// Seal friction of a passive actuator, valve pair (0, 0).
    pub passive_friction_n: f64,
}

impl Default for ActuatorParams {
    fn default() -> Self {
        ActuatorParams {
            push_force_n: 47.1,
            pull_force_n: 39.6,
            stroke_m: 0.100,
            max_speed_m_per_s: 1.0,
            pull_speed_m_per_s: None,
            valve_delay_s: 0.0,
            lock_max_force_n: 400.0,
            lock_stiffness_n_per_m: 20_000.0,
            lock_damping_n_s_per_m: 400.0,
            passive_friction_n: 5.0,
        }
    }
}

impl ActuatorParams {
    /// The piston's top speed while pulling.
    pub fn pull_speed(&self) -> f64 {
        self.pull_speed_m_per_s.unwrap_or(self.max_speed_m_per_s)
    }
}

/// Whether a value is 0, which the parameters' TOML leaves out (a key
/// added later keeps the TOML of a set that does not use it as it was).
fn is_zero(value: &f64) -> bool {
    *value == 0.0
}

/// Ground contact.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContactParams {
    /// Coulomb friction coefficient between feet (and frame) and ground.
    pub ground_friction: f64,
    /// Restitution of ground contacts.
    pub restitution: f64,
    /// A foot counts as touching when its gap to the ground is at most this.
    pub contact_threshold_m: f64,
}

impl Default for ContactParams {
    fn default() -> Self {
        ContactParams {
            ground_friction: 0.8,
            restitution: 0.0,
            contact_threshold_m: 0.001,
        }
    }
}

/// Integration settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolverParams {
    /// Physics steps per 25 ms control step.
    pub substeps: u32,
    /// Solver iterations (rapier's small steps) per physics step.
    pub solver_iterations: u32,
    /// Projected Gauss-Seidel iterations inside each solver iteration.
    pub pgs_iterations: u32,
    /// Stabilization (position-correction) iterations inside each solver
    /// iteration.
    pub stabilization_iterations: u32,
    /// Start each step's joint impulses from the last step's.
    pub warmstart_joints: bool,
    /// Penetration the contact solver leaves uncorrected (ground and end stops).
    pub allowed_penetration_m: f64,
    /// Natural frequency of contact constraints between moving bodies (the
    /// end stops); rapier's default is 30 Hz.
    pub contact_natural_frequency_hz: f64,
    /// Gravity, m/s^2, pointing down (-z).
    pub gravity_m_per_s2: f64,
    /// Angular damping of the rods, damping their free spin about their own axis.
    pub rod_angular_damping: f64,
}

impl Default for SolverParams {
    fn default() -> Self {
        SolverParams {
            substeps: 2,
            solver_iterations: 4,
            pgs_iterations: 2,
            stabilization_iterations: 0,
            warmstart_joints: false,
            allowed_penetration_m: 0.001,
            contact_natural_frequency_hz: 60.0,
            gravity_m_per_s2: 9.81,
            rod_angular_damping: 1.0,
        }
    }
}

/// A parameter outside its range, or a file that does not parse.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    #[error("cannot read {path}")]
    Read {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse {
        path: std::path::PathBuf,
        message: String,
    },
    #[error("{name} = {value} is out of range: {rule}")]
    OutOfRange {
        name: &'static str,
        value: f64,
        rule: &'static str,
    },
}

impl RobotParams {
    /// Reads overrides from a TOML file on top of the defaults, and validates.
    pub fn from_toml_file(path: &std::path::Path) -> Result<RobotParams, ParamsError> {
        let text = std::fs::read_to_string(path).map_err(|source| ParamsError::Read {
            path: path.to_owned(),
            source,
        })?;
        RobotParams::from_toml_str(&text).map_err(|err| match err {
            ParamsError::Parse { message, .. } => ParamsError::Parse {
                path: path.to_owned(),
                message,
            },
            other => other,
        })
    }

    /// Reads overrides from TOML text on top of the defaults, and validates.
    pub fn from_toml_str(text: &str) -> Result<RobotParams, ParamsError> {
        let params: RobotParams = toml::from_str(text).map_err(|err| ParamsError::Parse {
            path: "<config>".into(),
            message: err.message().to_owned() + &span_hint(text, err.span()),
        })?;
        params.validate()?;
        Ok(params)
    }

    /// The full parameter set as TOML (every value, for the record).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// The value of the numeric parameter `key` (as in the TOML file,
    /// `table.key`); `None` for a key that is not one. An unset
    /// `actuator.pull_speed_m_per_s` reads as the speed it stands for.
    pub fn value_of(&self, key: &str) -> Option<f64> {
        RULES
            .iter()
            .find(|rule| rule.key == key)
            .map(|rule| (rule.value)(self))
    }

    /// The same set with the numeric parameter `key` set to `value`,
    /// checked as a file would be.
    pub fn with_value(&self, key: &str, value: f64) -> Result<RobotParams, ParamsError> {
        let unknown = || ParamsError::Parse {
            path: "<parameter>".into(),
            message: format!("{key} is not a numeric robot parameter"),
        };
        if self.value_of(key).is_none() {
            return Err(unknown());
        }
        let (table, field) = key.split_once('.').ok_or_else(unknown)?;
        let mut whole: toml::Table = toml::Table::try_from(self).map_err(|_| unknown())?;
        let section = whole
            .get_mut(table)
            .and_then(toml::Value::as_table_mut)
            .ok_or_else(unknown)?;
        let integer = matches!(section.get(field), Some(toml::Value::Integer(_)));
        let entry = if integer {
            toml::Value::Integer(value.round() as i64)
        } else {
            toml::Value::Float(value)
        };
        section.insert(field.to_owned(), entry);
        let params: RobotParams =
            whole
                .try_into()
                .map_err(|err: toml::de::Error| ParamsError::Parse {
                    path: "<parameter>".into(),
                    message: err.message().to_owned(),
                })?;
        params.validate()?;
        Ok(params)
    }

    /// Checks every value against its physical range ([`RULES`], in
    /// order: the first broken is the error).
    pub fn validate(&self) -> Result<(), ParamsError> {
        for rule in RULES {
            let value = (rule.value)(self);
            let (ok, what) = match rule.range {
                Range::Positive => (value > 0.0, "must be a finite number > 0"),
                Range::NonNegative => (value >= 0.0, "must be a finite number >= 0"),
                Range::Within(min, max, what) => (value >= min && value <= max, what),
                Range::Holds(holds, what) => (holds(self), what),
            };
            if !(value.is_finite() && ok) {
                return Err(ParamsError::OutOfRange {
                    name: rule.key,
                    value,
                    rule: what,
                });
            }
        }
        Ok(())
    }
}

/// What a parameter's value must be.
#[derive(Debug, Clone, Copy)]
enum Range {
    Positive,
    NonNegative,
    /// In `[min, max]`, as the message says.
    Within(f64, f64, &'static str),
    /// What the function checks of the whole set (a bound set by another
    /// parameter), as the message says.
    Holds(fn(&RobotParams) -> bool, &'static str),
}

/// One parameter's check: its key in the TOML file, its value, its range.
struct Rule {
    key: &'static str,
    value: fn(&RobotParams) -> f64,
    range: Range,
}

macro_rules! rule {
    ($section:ident . $field:ident, $range:expr) => {
        Rule {
            key: concat!(stringify!($section), ".", stringify!($field)),
            value: |p| f64::from(p.$section.$field),
            range: $range,
        }
    };
}

/// Every parameter's range, checked in this order.
const RULES: &[Rule] = &[
    rule!(geometry.section_width_m, Range::Positive),
    rule!(geometry.section_height_m, Range::Positive),
    rule!(geometry.section_spacing_m, Range::Positive),
    rule!(geometry.foot_radius_m, Range::Positive),
    rule!(geometry.leg_length_m, Range::NonNegative),
    rule!(geometry.frame_tube_radius_m, Range::Positive),
    rule!(geometry.corner_anchor_radius_m, Range::Positive),
    rule!(geometry.edge_anchor_radius_m, Range::Positive),
    rule!(
        geometry.anchor_pair_half_angle_rad,
        Range::Within(0.0, 0.5, "must be in [0, 0.5] rad")
    ),
    rule!(geometry.rod_radius_m, Range::Positive),
    rule!(geometry.marker_radius_m, Range::Positive),
    rule!(geometry.payload_radius_m, Range::Positive),
    rule!(
        geometry.foot_radius_m,
        Range::Holds(
            |p| 2.0 * p.geometry.foot_radius_m
                < p.geometry.section_width_m.min(p.geometry.section_height_m),
            "feet must be smaller than the section"
        )
    ),
    rule!(mass.center_section_kg, Range::Positive),
    rule!(mass.payload_kg, Range::NonNegative),
    rule!(
        mass.payload_kg,
        Range::Holds(
            |p| p.mass.payload_kg < p.mass.center_section_kg,
            "must be less than mass.center_section_kg, which includes it"
        )
    ),
    rule!(mass.edge_section_kg, Range::Positive),
    rule!(mass.actuator_kg, Range::Positive),
    rule!(actuator.push_force_n, Range::NonNegative),
    rule!(actuator.pull_force_n, Range::NonNegative),
    rule!(
        actuator.stroke_m,
        Range::Within(1e-3, 1.0, "must be in [0.001, 1] m")
    ),
    rule!(actuator.max_speed_m_per_s, Range::Positive),
    Rule {
        key: "actuator.pull_speed_m_per_s",
        value: |p| p.actuator.pull_speed(),
        range: Range::Positive,
    },
    rule!(
        actuator.valve_delay_s,
        Range::Within(0.0, 0.5, "must be in [0, 0.5] s")
    ),
    rule!(actuator.lock_max_force_n, Range::NonNegative),
    rule!(actuator.lock_stiffness_n_per_m, Range::NonNegative),
    rule!(actuator.lock_damping_n_s_per_m, Range::NonNegative),
    rule!(actuator.passive_friction_n, Range::NonNegative),
    rule!(
        contact.ground_friction,
        Range::Within(0.0, 10.0, "must be in [0, 10]")
    ),
    rule!(
        contact.restitution,
        Range::Within(0.0, 1.0, "must be in [0, 1]")
    ),
    rule!(
        contact.contact_threshold_m,
        Range::Within(0.0, 0.05, "must be in [0, 0.05] m")
    ),
    rule!(
        solver.substeps,
        Range::Within(1.0, 100.0, "must be an integer in [1, 100]")
    ),
    rule!(
        solver.solver_iterations,
        Range::Within(1.0, 100.0, "must be an integer in [1, 100]")
    ),
    rule!(
        solver.pgs_iterations,
        Range::Within(1.0, 100.0, "must be an integer in [1, 100]")
    ),
    rule!(
        solver.stabilization_iterations,
        Range::Within(0.0, 100.0, "must be an integer in [0, 100]")
    ),
    rule!(
        solver.gravity_m_per_s2,
        Range::Within(0.0, 100.0, "must be in [0, 100]")
    ),
    rule!(solver.rod_angular_damping, Range::NonNegative),
    rule!(
        solver.contact_natural_frequency_hz,
        Range::Within(1.0, 1000.0, "must be in [1, 1000] Hz")
    ),
    rule!(
        solver.allowed_penetration_m,
        Range::Within(0.0, 0.05, "must be in [0, 0.05] m")
    ),
];

fn span_hint(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    match span {
        Some(span) => {
            let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
            format!(" (line {line})")
        }
        None => String::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_round_trip_through_toml() {
        let params = RobotParams::default();
        params.validate().expect("defaults valid");
        let text = params.to_toml_string();
        assert_eq!(RobotParams::from_toml_str(&text).expect("parses"), params);
    }

    #[test]
    fn keys_added_later_leave_the_default_toml_as_it_was() {
        let text = RobotParams::default().to_toml_string();
        assert!(
            !text.contains("pull_speed") && !text.contains("valve_delay"),
            "{text}"
        );
        let set = RobotParams::from_toml_str(
            "[actuator]\npull_speed_m_per_s = 0.4\nvalve_delay_s = 0.03\n",
        )
        .expect("valid");
        assert_eq!(set.actuator.pull_speed(), 0.4);
        assert_eq!(RobotParams::default().actuator.pull_speed(), 1.0);
        let again = RobotParams::from_toml_str(&set.to_toml_string()).expect("round trip");
        assert_eq!(again, set);
        // One value at a time, by its key.
        let slower = RobotParams::default()
            .with_value("actuator.pull_speed_m_per_s", 0.4)
            .expect("valid");
        assert_eq!(slower.actuator.pull_speed_m_per_s, Some(0.4));
        assert_eq!(slower.value_of("actuator.pull_speed_m_per_s"), Some(0.4));
        let grippier = RobotParams::default()
            .with_value("contact.ground_friction", 0.65)
            .expect("valid");
        assert_eq!(grippier.contact.ground_friction, 0.65);
        assert_eq!(
            RobotParams {
                contact: RobotParams::default().contact,
                ..grippier.clone()
            },
            RobotParams::default(),
            "nothing else changed"
        );
        assert!(
            RobotParams::default()
                .with_value("contact.nothing", 1.0)
                .is_err()
        );
        assert!(
            RobotParams::default()
                .with_value("actuator.valve_delay_s", 1.0)
                .is_err()
        );
        let err = RobotParams::from_toml_str("[actuator]\nvalve_delay_s = 1.0\n").unwrap_err();
        assert!(err.to_string().contains("actuator.valve_delay_s"), "{err}");
        let err = RobotParams::from_toml_str("[actuator]\npull_speed_m_per_s = 0.0\n").unwrap_err();
        assert!(
            err.to_string().contains("actuator.pull_speed_m_per_s"),
            "{err}"
        );
    }

    #[test]
    fn a_partial_file_overrides_only_what_it_names() {
        let params = RobotParams::from_toml_str("[contact]\nground_friction = 0.5\n").expect("ok");
        assert_eq!(params.contact.ground_friction, 0.5);
        assert_eq!(params.actuator, ActuatorParams::default());
    }

    #[test]
    fn unknown_keys_are_refused_with_their_name() {
        let err = RobotParams::from_toml_str("[contact]\nground_frict = 0.5\n").unwrap_err();
        let text = err.to_string();
        assert!(text.contains("ground_frict"), "{text}");
        assert!(text.contains("line 2"), "{text}");
    }

    #[test]
    fn out_of_range_values_are_refused_with_their_name() {
        let err = RobotParams::from_toml_str("[actuator]\nstroke_m = -1.0\n").unwrap_err();
        assert!(err.to_string().contains("actuator.stroke_m"), "{err}");
        let err = RobotParams::from_toml_str("[solver]\nsubsteps = 0\n").unwrap_err();
        assert!(err.to_string().contains("solver.substeps"), "{err}");
    }

    #[test]
    fn every_numeric_parameter_has_a_rule_and_each_rule_refuses_nan() {
        // Every key of the full TOML that is a number is checked.
        // Every key there is: those left out by default set too.
        let mut every = RobotParams::default();
        every.actuator.pull_speed_m_per_s = Some(0.5);
        every.actuator.valve_delay_s = 0.01;
        let full: toml::Table = toml::from_str(&every.to_toml_string()).expect("toml");
        let mut numeric = Vec::new();
        for (section, table) in &full {
            for (key, value) in table.as_table().expect("sections") {
                if value.is_float() || value.is_integer() {
                    numeric.push(format!("{section}.{key}"));
                }
            }
        }
        for key in &numeric {
            assert!(RULES.iter().any(|r| r.key == key), "{key} has no rule");
        }
        // A rule's key names a parameter (no typo in the table).
        for rule in RULES {
            assert!(numeric.iter().any(|k| k == rule.key), "{}", rule.key);
        }
        // NaN breaks every float rule with the key's own name.
        for (section, key) in [("contact", "ground_friction"), ("geometry", "rod_radius_m")] {
            let text = format!("[{section}]\n{key} = nan\n");
            let err = RobotParams::from_toml_str(&text).unwrap_err().to_string();
            assert!(err.contains(&format!("{section}.{key} = NaN")), "{err}");
        }
        // The bounds between parameters.
        let err = RobotParams::from_toml_str("[mass]\npayload_kg = 100.0\n").unwrap_err();
        assert!(
            err.to_string()
                .contains("must be less than mass.center_section_kg"),
            "{err}"
        );
        let err = RobotParams::from_toml_str("[geometry]\nfoot_radius_m = 1.0\n").unwrap_err();
        assert!(err.to_string().contains("feet must be smaller"), "{err}");
    }
}
