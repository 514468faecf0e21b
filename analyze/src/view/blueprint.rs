//! The default layout: the robot on the left; contact and valve lanes, then
//! tabs of plots and the evaluation's text, on the right.

use super::rerun::blueprint::{
    Blueprint, BlueprintPanel, Horizontal, SelectionPanel, Spatial2DView, Spatial3DView,
    StateTimelineView, Tabs, TextDocumentView, TimePanel, TimeSeriesView, Vertical,
};

use super::{SIM_TIME, rerun};

/// The layout every recording of `analyze view` starts with; a hardware
/// record's has the overhead camera under the robot.
pub fn blueprint(camera: bool) -> Blueprint {
    let robot3d = Spatial3DView::new("Robot")
        .with_origin("/")
        .with_contents(["/robot/**"]);
    let robot: rerun::blueprint::ContainerLike = if camera {
        Vertical::new([
            robot3d.into(),
            Spatial2DView::new("Overhead camera")
                .with_origin("/camera")
                .into(),
        ])
        .into()
    } else {
        robot3d.into()
    };
    let lanes = Vertical::new([
        StateTimelineView::new("Foot contacts")
            .with_origin("/contacts")
            .with_contents(["/contacts/**"])
            .into(),
        StateTimelineView::new("Valve pairs")
            .with_origin("/valves")
            .with_contents(["/valves/**"])
            .into(),
    ]);
    let plots = Tabs::new([
        TimeSeriesView::new("Actuator extension (mm)")
            .with_origin("/plots/extension_mm")
            .into(),
        TimeSeriesView::new("Valve bits")
            .with_origin("/plots/valve_bits")
            .into(),
        TimeSeriesView::new(if camera {
            "Fitness (px)"
        } else {
            "Fitness (m)"
        })
        .with_origin("/plots/fitness_m")
        .into(),
        TimeSeriesView::new("Dynamic fraction")
            .with_origin("/plots/dynamic_fraction")
            .into(),
        TextDocumentView::new("Evaluation")
            .with_origin("/evaluation")
            .into(),
    ]);
    let right = Vertical::new([lanes.into(), plots.into()]).with_row_shares([0.55, 0.45]);
    Blueprint::new(Horizontal::new([robot, right.into()]).with_column_shares([0.55, 0.45]))
        .with_blueprint_panel(
            BlueprintPanel::new().with_state(rerun::blueprint::components::PanelState::Collapsed),
        )
        .with_selection_panel(
            SelectionPanel::new().with_state(rerun::blueprint::components::PanelState::Collapsed),
        )
        .with_time_panel(TimePanel::new().with_timeline(SIM_TIME))
}
