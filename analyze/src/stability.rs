//! Static stability of a control step (section 3, Eq. 1, Fig. 8).

use glam::DVec2;
use nonaped_schemas::contract::GROUND_FEET;

/// Fig. 8's classes of a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stability {
    Stable,
    /// Two or fewer feet on the ground (Fig. 8's short boxes).
    FewFeet,
    /// Only a triplet that cannot stand: the left three, the right three, or
    /// both feet of an end section with one centre foot (Fig. 8's tall boxes).
    UnstableTriplet,
}

impl Stability {
    /// Statically unstable, either way.
    pub fn is_unstable(self) -> bool {
        self != Stability::Stable
    }
}

/// The paper's rule on the six ground feet (LF RF LC RC LB RB).
pub fn classify(contact: [bool; GROUND_FEET]) -> Stability {
    let touching = contact.iter().filter(|&&c| c).count();
    if touching <= 2 {
        return Stability::FewFeet;
    }
    if touching > 3 {
        return Stability::Stable;
    }
    let [lf, rf, lc, rc, lb, rb] = contact;
    let left = lf && lc && lb;
    let right = rf && rc && rb;
    // Section 3: "only three feet forming a corner (ie., the two front feet
    // and the middle left foot)": both feet of an end section, one centre foot.
    let corner = (lf && rf && (lc || rc)) || (lb && rb && (lc || rc));
    if left || right || corner {
        Stability::UnstableTriplet
    } else {
        Stability::Stable
    }
}

/// The share of steps that are statically unstable. The paper divides by
/// 400 (Eq. 1); we divide by the steps given (the gait steps recorded).
pub fn dynamic_fraction(steps: impl IntoIterator<Item = Stability>) -> Option<f64> {
    let (mut unstable, mut total) = (0usize, 0usize);
    for stability in steps {
        total += 1;
        unstable += usize::from(stability.is_unstable());
    }
    (total > 0).then(|| unstable as f64 / total as f64)
}

/// The geometric rule the paper's definition rests on: is the ground
/// projection of the centre of mass outside the support polygon (the convex
/// hull) of the touching feet? Fewer than three feet (or collinear ones)
/// support nothing. A point on the polygon's edge counts as inside.
pub fn com_outside_support(com_xy: DVec2, feet_xy: &[DVec2]) -> bool {
    let hull = convex_hull(feet_xy);
    if hull.len() < 3 {
        return true;
    }
    let n = hull.len();
    (0..n).any(|i| {
        let (a, b) = (hull[i], hull[(i + 1) % n]);
        cross(a, b, com_xy) < -1e-12
    })
}

/// Positive when `o`, `a`, `b` turn counter-clockwise.
fn cross(o: DVec2, a: DVec2, b: DVec2) -> f64 {
    (a - o).perp_dot(b - o)
}

/// Counter-clockwise convex hull without collinear points (Andrew's monotone chain).
pub fn convex_hull(points: &[DVec2]) -> Vec<DVec2> {
    let mut sorted: Vec<DVec2> = points.to_vec();
    sorted.sort_by(|p, q| p.x.total_cmp(&q.x).then(p.y.total_cmp(&q.y)));
    sorted.dedup();
    if sorted.len() < 3 {
        return sorted;
    }
    let mut hull: Vec<DVec2> = Vec::with_capacity(2 * sorted.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &DVec2>> = if pass == 0 {
            Box::new(sorted.iter())
        } else {
            Box::new(sorted.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [bool; 6] = [true; 6];

    fn feet(names: &[&str]) -> [bool; 6] {
        let order = ["LF", "RF", "LC", "RC", "LB", "RB"];
        std::array::from_fn(|i| names.contains(&order[i]))
    }

    #[test]
    fn two_or_fewer_feet_are_unstable() {
        assert_eq!(classify([false; 6]), Stability::FewFeet);
        assert_eq!(classify(feet(&["LC"])), Stability::FewFeet);
        assert_eq!(classify(feet(&["LC", "RC"])), Stability::FewFeet);
        assert_eq!(classify(feet(&["LF", "RB"])), Stability::FewFeet);
    }

    #[test]
    fn left_three_and_right_three_are_unstable() {
        assert_eq!(
            classify(feet(&["LF", "LC", "LB"])),
            Stability::UnstableTriplet
        );
        assert_eq!(
            classify(feet(&["RF", "RC", "RB"])),
            Stability::UnstableTriplet
        );
    }

    #[test]
    fn each_corner_triplet_is_unstable() {
        for corner in [
            ["LF", "RF", "LC"],
            ["LF", "RF", "RC"],
            ["LB", "RB", "LC"],
            ["LB", "RB", "RC"],
        ] {
            assert_eq!(
                classify(feet(&corner)),
                Stability::UnstableTriplet,
                "{corner:?}"
            );
        }
    }

    #[test]
    fn other_triplets_and_four_or_more_feet_are_stable() {
        for stable in [
            vec!["LF", "RC", "LB"],
            vec!["RF", "LC", "RB"],
            vec!["LF", "RF", "LB"],
            vec!["LF", "RB", "RF"],
            vec!["LF", "LC", "RB"],
            vec!["LC", "RC", "LB"],
            vec!["LF", "RF", "LB", "RB"],
            vec!["LF", "LC", "LB", "RC"],
        ] {
            assert_eq!(classify(feet(&stable)), Stability::Stable, "{stable:?}");
        }
        assert_eq!(classify(ALL), Stability::Stable);
        // Every 3-subset: exactly 2 sides + 4 corners = 6 of the 20 are unstable.
        let unstable = (0u32..64)
            .filter(|m| m.count_ones() == 3)
            .filter(|m| classify(std::array::from_fn(|i| m >> i & 1 == 1)).is_unstable())
            .count();
        assert_eq!(unstable, 6);
    }

    #[test]
    fn dynamic_fraction_is_the_unstable_share() {
        let steps = [
            Stability::Stable,
            Stability::FewFeet,
            Stability::UnstableTriplet,
            Stability::Stable,
        ];
        assert_eq!(dynamic_fraction(steps), Some(0.5));
        assert_eq!(dynamic_fraction([]), None);
    }

    fn points<const N: usize>(xy: [[f64; 2]; N]) -> Vec<DVec2> {
        xy.map(DVec2::from).to_vec()
    }

    fn outside(com: [f64; 2], feet: &[DVec2]) -> bool {
        com_outside_support(DVec2::from(com), feet)
    }

    #[test]
    fn support_polygon_on_hand_built_cases() {
        let square = points([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]);
        assert!(!outside([0.5, 0.5], &square));
        assert!(outside([1.5, 0.5], &square));
        assert!(outside([-0.01, 0.5], &square));
        // On an edge and on a corner: inside.
        assert!(!outside([1.0, 0.5], &square));
        assert!(!outside([0.0, 0.0], &square));
        // The order of the feet does not matter; an inner foot changes nothing.
        let shuffled = points([[1.0, 1.0], [0.0, 0.0], [0.3, 0.6], [0.0, 1.0], [1.0, 0.0]]);
        assert!(!outside([0.9, 0.1], &shuffled));
        // A triangle: the centroid is inside, a point past its hypotenuse outside.
        let triangle = points([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]);
        assert!(!outside([0.3, 0.3], &triangle));
        assert!(outside([0.6, 0.6], &triangle));
        // Two feet or collinear feet support nothing.
        assert!(outside([0.5, 0.0], &points([[0.0, 0.0], [1.0, 0.0]])));
        assert!(outside(
            [0.5, 0.0],
            &points([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]])
        ));
        assert!(outside([0.0, 0.0], &[]));
    }
}
