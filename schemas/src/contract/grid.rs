//! How finely a record keeps poses: the grid that `/tf` and
//! `/robot/points` round to, declared on `/run` (`pose_grid_bits`).
//!
//! A pose in the simulation is seven f32 values, and after zstd their low
//! mantissa bits are most of a record (docs/record.md, "Size"). Rounded
//! to a power-of-two grid, a value's low bits are zeros, which compress
//! away; the grid is a power of two so that the rounded value is exact in
//! the record's doubles and the same in every reader.

use glam::{DQuat, DVec3};

use super::Pose;

/// The grid a new run's record keeps poses on (`RunSettings`' default):
/// translations to 2⁻¹⁶ m (15 µm, the precision an f32 position has
/// between 128 and 256 m from the origin), quaternion components to 2⁻¹⁸.
pub const DEFAULT_POSE_GRID_BITS: u32 = 16;

/// The finest and coarsest grids a run may ask for (bits; 0 is exact).
pub const POSE_GRID_BITS: std::ops::RangeInclusive<u32> = 8..=30;

/// How many more bits a quaternion component keeps than a translation:
/// a component off by ε turns the body by about 2ε rad, which moves a
/// point 0.5 m from the body's origin by ε m, the translation's error.
const ROTATION_EXTRA_BITS: u32 = 2;

/// The grid of a record's poses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PoseGrid {
    /// The values as the robot reported them (f32 in simulation). Records
    /// without `pose_grid_bits` on `/run` (before 0.3.0) are exact.
    #[default]
    Exact,
    /// Translations rounded to the nearest multiple of 2^-bits m and
    /// quaternion components to the nearest multiple of 2^-(bits + 2).
    Bits(u32),
}

impl PoseGrid {
    /// The grid `/run`'s `pose_grid_bits` declares (0: exact).
    pub fn from_bits(bits: u32) -> PoseGrid {
        if bits == 0 {
            PoseGrid::Exact
        } else {
            PoseGrid::Bits(bits)
        }
    }

    /// `/run`'s `pose_grid_bits` of the grid.
    pub fn bits(self) -> u32 {
        match self {
            PoseGrid::Exact => 0,
            PoseGrid::Bits(bits) => bits,
        }
    }

    /// The spacing of translations, in metres (`None` when exact).
    pub fn translation_step_m(self) -> Option<f64> {
        match self {
            PoseGrid::Exact => None,
            PoseGrid::Bits(bits) => Some(step(bits)),
        }
    }

    /// The spacing of quaternion components (`None` when exact).
    pub fn rotation_step(self) -> Option<f64> {
        match self {
            PoseGrid::Exact => None,
            PoseGrid::Bits(bits) => Some(step(bits + ROTATION_EXTRA_BITS)),
        }
    }

    /// A position (metres) on the grid.
    pub fn position(self, p: DVec3) -> DVec3 {
        match self.translation_step_m() {
            None => p,
            Some(step) => DVec3::from_array(p.to_array().map(|c| round(c, step))),
        }
    }

    /// A pose on the grid. The rounded quaternion is unit to within a
    /// grid step of each component; it is not renormalised, which would
    /// take it off the grid again.
    pub fn pose(self, pose: Pose) -> Pose {
        let Some(step) = self.rotation_step() else {
            return pose;
        };
        let q = pose.rotation.to_array().map(|c| round(c, step));
        Pose {
            translation_m: self.position(pose.translation_m),
            rotation: DQuat::from_array(q),
        }
    }
}

/// 2^-bits, exactly.
fn step(bits: u32) -> f64 {
    f64::from_bits((1023 - u64::from(bits.min(1022))) << 52)
}

/// `value` rounded to the nearest multiple of `step` (a power of two), ties
/// away from zero. Exact: `value / step` only moves the exponent.
fn round(value: f64, step: f64) -> f64 {
    (value / step).round() * step
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_are_the_powers_of_two() {
        assert_eq!(PoseGrid::Bits(16).translation_step_m(), Some(1.0 / 65536.0));
        assert_eq!(PoseGrid::Bits(16).rotation_step(), Some(1.0 / 262_144.0));
        assert_eq!(PoseGrid::Bits(8).translation_step_m(), Some(0.00390625));
        assert_eq!(PoseGrid::Exact.translation_step_m(), None);
        assert_eq!(PoseGrid::from_bits(0), PoseGrid::Exact);
        assert_eq!(PoseGrid::from_bits(16).bits(), 16);
    }

    #[test]
    fn rounds_to_the_nearest_multiple() {
        let grid = PoseGrid::Bits(4); // 1/16 m
        let p = grid.position(DVec3::new(0.03, -0.03125, 1.0 / 3.0));
        // 0.03 m is 0.48 steps; -1/32 is half a step, away from zero; 1/3
        // m is 5.33 steps.
        assert_eq!(p, DVec3::new(0.0, -0.0625, 0.3125));
        let exact = DVec3::new(0.1, 0.2, 0.3);
        assert_eq!(PoseGrid::Exact.position(exact), exact);
    }

    #[test]
    fn a_rounded_pose_is_within_half_a_step_and_has_short_mantissas() {
        let grid = PoseGrid::Bits(16);
        let pose = Pose {
            translation_m: DVec3::new(0.123_456_789, -1.987_654_321, 0.000_012_3),
            rotation: DQuat::from_axis_angle(DVec3::new(1.0, 2.0, 3.0).normalize(), 0.7),
        };
        let rounded = grid.pose(pose);
        let (t, r) = (1.0 / 65536.0, 1.0 / 262_144.0);
        for (a, b) in pose
            .translation_m
            .to_array()
            .iter()
            .zip(rounded.translation_m.to_array())
        {
            assert!((a - b).abs() <= t / 2.0);
            // A multiple of 2^-16 below 2 m needs at most 17 significant
            // bits: the other 36 of the mantissa are zero.
            assert_eq!(b.to_bits() & ((1 << 36) - 1), 0, "{b}");
        }
        for (a, b) in pose
            .rotation
            .to_array()
            .iter()
            .zip(rounded.rotation.to_array())
        {
            assert!((a - b).abs() <= r / 2.0);
            assert_eq!((b / r).fract(), 0.0);
        }
        assert!((rounded.rotation.length() - 1.0).abs() < 2.0 * r);
    }
}
