//! Lanes (Rerun state timelines): each foot's contact, section 3's
//! stability class, and each actuator's valve pair, a row where the state
//! changes.

use nonaped_schemas::contract::{FOOT_NAMES, INIT_STEPS, ValvePair};
use nonaped_schemas::{StampedCommand, StampedSample};

use super::{Painter, Result, changes, rerun};
use crate::metrics::ground_feet;
use crate::stability::{self, Stability};

pub(super) const TOUCH: &str = "touch";
pub(super) const AIR: &str = "air";
pub(super) const TOUCH_COLOR: u32 = 0x2C_A0_2C_FF;
pub(super) const AIR_COLOR: u32 = 0xD6_D6_D6_FF;
pub(super) const UNSUPPORTED_COLOR: u32 = 0xD6_27_28_FF;

/// The colour of a valve pair's state, in lanes and on the actuators.
pub(super) fn pair_color(pair: ValvePair) -> u32 {
    match pair {
        ValvePair::Push => 0xE8_6A_17_FF,
        ValvePair::Pull => 0x1F_77_B4_FF,
        ValvePair::Lock => 0x30_30_30_FF,
        ValvePair::Passive => 0xB4_B4_B4_FF,
    }
}

fn stability_label(stability: Stability) -> &'static str {
    match stability {
        Stability::Stable => "stable",
        Stability::FewFeet => "two or fewer feet",
        Stability::UnstableTriplet => "unstable triplet",
    }
}

/// The lanes' values and colours.
pub(super) fn statics(painter: &Painter) -> Result<()> {
    let rec = &painter.rec;
    let lane_style = |values: &[&str], colors: &[u32]| {
        rerun::StateConfiguration::new()
            .with_values(values.iter().map(|v| v.to_string()))
            .with_colors(colors.to_vec())
    };
    for name in FOOT_NAMES {
        rec.log_static(
            format!("contacts/{name}"),
            &lane_style(&[TOUCH, AIR], &[TOUCH_COLOR, AIR_COLOR]),
        )?;
    }
    rec.log_static(
        "contacts/stability",
        &lane_style(
            &[
                stability_label(Stability::Stable),
                stability_label(Stability::FewFeet),
                stability_label(Stability::UnstableTriplet),
            ],
            &[0x9E_DA_9E_FF, 0xF4_A2_59_FF, UNSUPPORTED_COLOR],
        ),
    )?;
    let labels: Vec<&str> = ValvePair::ALL.iter().map(|p| p.label()).collect();
    let colors: Vec<u32> = ValvePair::ALL.into_iter().map(pair_color).collect();
    for actuator in &painter.robot.actuators {
        rec.log_static(
            format!("valves/a{:02}", actuator.index + 1),
            &lane_style(&labels, &colors),
        )?;
    }
    Ok(())
}

/// Each valve pair's state as a lane (a row where it changes, and at the
/// start of the evaluation).
pub(super) fn valves(painter: &Painter, id: u64, commands: &[StampedCommand]) -> Result<()> {
    for actuator in &painter.robot.actuators {
        let k = actuator.index as usize;
        let changes = changes(
            commands
                .iter()
                .map(|c| (c.log_time_ns, ValvePair::of(c.command.valves, k))),
        );
        let times: Vec<u64> = changes.iter().map(|&(t, _)| t).collect();
        painter.rec.send_columns(
            format!("valves/a{:02}", k + 1),
            painter.timelines(&times, id),
            rerun::StateChange::update_fields()
                .with_state(changes.iter().map(|&(_, pair)| pair.label()))
                .columns_of_unit_batches()?,
        )?;
    }
    Ok(())
}

/// Foot contacts and the paper's stability class as lanes.
pub(super) fn contacts(painter: &Painter, id: u64, samples: &[StampedSample]) -> Result<()> {
    let rec = &painter.rec;
    for (i, name) in FOOT_NAMES.iter().enumerate() {
        let changes = changes(
            samples
                .iter()
                .map(|s| (s.log_time_ns, s.sample.foot_contact[i])),
        );
        let times: Vec<u64> = changes.iter().map(|&(t, _)| t).collect();
        rec.send_columns(
            format!("contacts/{name}"),
            painter.timelines(&times, id),
            rerun::StateChange::update_fields()
                .with_state(changes.iter().map(|&(_, c)| if c { TOUCH } else { AIR }))
                .columns_of_unit_batches()?,
        )?;
    }
    let changes = changes(samples.iter().map(|s| {
        let class = if s.sample.step < INIT_STEPS {
            "initialisation"
        } else {
            stability_label(stability::classify(ground_feet(s.sample.contact_bits())))
        };
        (s.log_time_ns, class)
    }));
    let times: Vec<u64> = changes.iter().map(|&(t, _)| t).collect();
    rec.send_columns(
        "contacts/stability",
        painter.timelines(&times, id),
        rerun::StateChange::update_fields()
            .with_state(changes.iter().map(|&(_, c)| c))
            .columns_of_unit_batches()?,
    )?;
    Ok(())
}
