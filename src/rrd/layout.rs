//! Viewer layouts (rerun blueprints) of replays and training files, written as blueprint
//! entities by hand: rerun 0.36's Rust builder keeps each view's id to itself, so nothing can
//! be logged beside a view, such as the eye that looks through a replay's camera.
use anyhow::Result;
use rerun::{RecordingStream, RecordingStreamBuilder};

use super::{ReplayEye, APP_ID};

/// Which of the optional series episode 0 of a replay has, for the layout to plot.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Episode0Series {
    /// The critic's value (a policy acted, not a baseline).
    pub value: bool,
    /// The ground's force on a body (the ground touched the robot).
    pub ground_force: bool,
    /// The task's info terms (a velocity, a command and its errors).
    pub info: bool,
}

/// Sends the viewer layout of a replay: one 3D view per episode (as tabs), beside the
/// rewards, the controls, the critic's value against the return to go, the task's info terms
/// and the ground's force on each body (those of them episode 0 has), and the episode events of episode 0, on the
/// `step` timeline. With an `eye`, each episode's view looks through that episode's camera.
pub(super) fn send_replay_layout(
    stream: &RecordingStream,
    episodes: usize,
    eye: Option<&ReplayEye>,
    has: Episode0Series,
) -> Result<()> {
    use rerun::external::re_sdk_types::blueprint::archetypes::TimePanelBlueprint;
    use rerun::external::re_sdk_types::blueprint::components::{ContainerKind, TimelineName};
    let mut bp = BlueprintWriter::new(stream)?;
    let mut scenes = Vec::with_capacity(episodes);
    for k in 0..episodes {
        scenes.push(bp.scene(&format!("episode {k}"), &format!("episode_{k}/world"), eye)?);
    }
    let mut plots = vec![
        bp.view("TimeSeries", "reward (episode 0)", "episode_0/reward")?,
        bp.view("TimeSeries", "actions (episode 0)", "episode_0/actions")?,
    ];
    if has.value {
        plots.push(bp.view(
            "TimeSeries",
            "value and return to go (episode 0)",
            "episode_0/value",
        )?);
    }
    if has.info {
        plots.push(bp.view("TimeSeries", "task info (episode 0)", "episode_0/info")?);
    }
    if has.ground_force {
        plots.push(bp.view(
            "TimeSeries",
            "ground force on each body, N (episode 0)",
            "episode_0/ground_force",
        )?);
    }
    plots.push(bp.view("TextLog", "events", "/")?);
    let tabs = bp.container(ContainerKind::Tabs, &scenes, &[])?;
    let plots = bp.container(ContainerKind::Vertical, &plots, &[])?;
    let root = bp.container(ContainerKind::Horizontal, &[tabs, plots], &[3.0, 2.0])?;
    bp.send(
        stream,
        &root,
        TimePanelBlueprint::new().with_timeline(TimelineName("step".into())),
    )
}

/// Sends the viewer layout of a training run's file: one 3D view per replay so far (as tabs),
/// each looking through its following camera if any, beside the episode return and the
/// losses. The time panel starts paused on `global_step`, where the curves are and each
/// replay, from its training step on, shows its last pose; on `step` the replays play. (A
/// rerun view cannot choose its own timeline: rerun issue #6828.)
pub(super) fn send_training_layout(
    stream: &RecordingStream,
    replays: &[(u64, u64)],
    eye: Option<&ReplayEye>,
) -> Result<()> {
    use rerun::external::re_sdk_types::blueprint::archetypes::TimePanelBlueprint;
    use rerun::external::re_sdk_types::blueprint::components::{
        ContainerKind, PlayState, TimelineName,
    };
    let mut bp = BlueprintWriter::new(stream)?;
    let mut scenes = Vec::with_capacity(replays.len());
    for &(iteration, step) in replays {
        scenes.push(bp.scene(
            &format!("iteration {iteration}, at step {step} (plays on `step`)"),
            &format!("replays/iter_{iteration}/world"),
            eye,
        )?);
    }
    let plots = [
        bp.view("TimeSeries", "episode return", "train/episode_return_mean")?,
        bp.view_of(
            "TimeSeries",
            "policy and value loss",
            "train",
            &["+ $origin/policy_loss", "+ $origin/value_loss"],
        )?,
    ];
    let plots = bp.container(ContainerKind::Vertical, &plots, &[])?;
    let root = if scenes.is_empty() {
        plots
    } else {
        let tabs = bp.container(ContainerKind::Tabs, &scenes, &[])?;
        bp.container(ContainerKind::Horizontal, &[tabs, plots], &[3.0, 2.0])?
    };
    bp.send(
        stream,
        &root,
        TimePanelBlueprint::new()
            .with_timeline(TimelineName("global_step".into()))
            .with_play_state(PlayState::Paused),
    )
}

/// One view or container of a blueprint: its entity path and id.
struct BlueprintItem {
    path: String,
    id: rerun::external::re_sdk_types::datatypes::Uuid,
}

/// Writes a blueprint's entities by hand. rerun 0.36's Rust builder keeps each view's id to
/// itself, so nothing can be logged beside a view: its eye, for one, which Python's builder
/// can set.
struct BlueprintWriter {
    rec: RecordingStream,
    storage: rerun::sink::MemorySinkStorage,
}

impl BlueprintWriter {
    /// A blueprint for the application of `recording`.
    fn new(recording: &RecordingStream) -> Result<Self> {
        let app = recording
            .store_info()
            .map_or_else(|| APP_ID.into(), |info| info.application_id().clone());
        let (rec, storage) = RecordingStreamBuilder::new(app).blueprint().memory()?;
        // The viewer reads blueprint data on this timeline.
        rec.set_time_sequence("blueprint", 0);
        Ok(Self { rec, storage })
    }

    /// A fresh id. Random, as rerun's own builder makes them: the viewer keeps each view's
    /// state by its id across the layouts it is sent (a training run sends one per replay,
    /// and files of one application share their layouts), so a number reused for a view of
    /// another kind broke it ("Failed to downcast view's state").
    fn next(&mut self, kind: &str) -> BlueprintItem {
        let id = rerun::external::re_sdk_types::datatypes::Uuid::random();
        BlueprintItem {
            path: format!("{kind}/{id}"),
            id,
        }
    }

    /// A view of `class` named `name` that shows everything under `origin`.
    fn view(&mut self, class: &str, name: &str, origin: &str) -> Result<BlueprintItem> {
        self.view_of(class, name, origin, &["$origin/**"])
    }

    /// A view of `class` named `name` at `origin` that shows what the `queries` (rerun's
    /// entity query expressions) take.
    fn view_of(
        &mut self,
        class: &str,
        name: &str,
        origin: &str,
        queries: &[&str],
    ) -> Result<BlueprintItem> {
        use rerun::external::re_sdk_types::blueprint::archetypes::{ViewBlueprint, ViewContents};
        let item = self.next("view");
        self.rec.log(
            format!("{}/ViewContents", item.path),
            &ViewContents::new(queries.iter().copied()),
        )?;
        self.rec.log(
            item.path.as_str(),
            &ViewBlueprint::new(class)
                .with_display_name(name)
                .with_space_origin(origin),
        )?;
        Ok(item)
    }

    /// A container of `kind` holding `contents`, with column shares if given.
    fn container(
        &mut self,
        kind: rerun::external::re_sdk_types::blueprint::components::ContainerKind,
        contents: &[BlueprintItem],
        column_shares: &[f32],
    ) -> Result<BlueprintItem> {
        use rerun::external::re_sdk_types::blueprint::archetypes::ContainerBlueprint;
        let item = self.next("container");
        let mut arch =
            ContainerBlueprint::new(kind).with_contents(contents.iter().map(|c| c.path.as_str()));
        if !column_shares.is_empty() {
            arch = arch.with_col_shares(column_shares.iter().copied());
        }
        self.rec.log(item.path.as_str(), &arch)?;
        Ok(item)
    }

    /// A 3D view of everything under `origin`, looking through the episode's camera if
    /// there is one.
    fn scene(
        &mut self,
        name: &str,
        origin: &str,
        eye: Option<&ReplayEye>,
    ) -> Result<BlueprintItem> {
        use rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D;
        let view = self.view("3D", name, origin)?;
        if let Some(eye) = eye {
            self.rec.log(
                format!("{}/EyeControls3D", view.path),
                &EyeControls3D::new().with_tracking_entity(format!("/{origin}/{}", eye.entity)),
            )?;
        }
        Ok(view)
    }

    /// Sends the blueprint, with `root` as the whole viewport and `time_panel`'s settings,
    /// through `recording`, and makes it the active and default layout.
    fn send(
        self,
        recording: &RecordingStream,
        root: &BlueprintItem,
        time_panel: rerun::external::re_sdk_types::blueprint::archetypes::TimePanelBlueprint,
    ) -> Result<()> {
        use rerun::external::re_sdk_types::blueprint::archetypes::ViewportBlueprint;
        use rerun::external::re_sdk_types::blueprint::components::RootContainer;
        self.rec.log(
            "viewport",
            &ViewportBlueprint::new().with_root_container(RootContainer(root.id)),
        )?;
        self.rec.log("time_panel", &time_panel)?;
        self.rec.flush_blocking()?;
        let msgs = self.storage.take();
        let Some(first) = msgs.first() else {
            anyhow::bail!("the replay layout came out empty");
        };
        let activation = rerun::external::re_log_types::BlueprintActivationCommand {
            blueprint_id: first.store_id().clone(),
            make_active: true,
            make_default: true,
        };
        recording.send_blueprint(msgs, activation);
        Ok(())
    }
}
