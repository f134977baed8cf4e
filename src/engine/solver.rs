//! One time step in the paper's order, with per-stage timers:
//! half kick + drift + rotation → sphere positions → (neighbour rebuild) → contact forces →
//! gravity + reduction onto bodies → half kick.
//!
//! Forces are computed without locks and in a fixed order, whatever the thread count:
//! pass A evaluates every listed pair independently (force and spring of pair k written to slot k);
//! pass B gathers, for each sphere, its own row, then the pairs where it is the second partner (in
//! pair order), then the plate; pass C sums the spheres of each body. So 1 and N threads give the
//! same bits.

use crate::config::{Config, ConfigError, ListChoice, RebuildRule};
use crate::engine::blocks::BlockChooser;
use crate::engine::contact::kernel::{self, Inputs, Outputs, PairStore, View};
use crate::engine::contact::law::{plate_pair, DampingTable};
use crate::engine::contact::near::NearCache;
use crate::engine::contact::ContactHistory;
use crate::engine::fused::{Acc, Plate, StepFinish};
use crate::engine::integrate;
use crate::engine::integrate::BodyPtrs;
use crate::engine::neighbor::NeighborList;
use crate::engine::params::{StepParams, TimeStepError};
use crate::engine::rebuild::BuildDrift;
use crate::engine::state::{Bodies, BuildRef, Kin, Pos, Spheres, System};
use crate::support::team::Team;
use crate::support::vec3::{self, V3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Why a run stopped early.
#[derive(Debug, thiserror::Error)]
pub enum SolverError {
    #[error("blow-up at step {step}: body {body} has a non-finite position")]
    NonFinite { step: u64, body: u32 },
    #[error("blow-up at step {step}: overlap {overlap:.4} between bodies {body_a} and {body_b} exceeds run.max_overlap = {limit} of the smaller diameter")]
    Overlap {
        step: u64,
        body_a: u32,
        body_b: u32,
        overlap: f64,
        limit: f64,
    },
    #[error("body {body} escaped at step {step}: y = {y:.3} is {where_}")]
    Escaped {
        step: u64,
        body: u32,
        y: f64,
        where_: String,
    },
    #[error("inconsistent state (a damaged or foreign checkpoint?): {0}")]
    BadState(String),
    #[error(transparent)]
    TimeStep(#[from] TimeStepError),
}

/// A change of the Verlet list's settings made by [`Solver::change_list`]: at `step`, the skin
/// [d] and the rebuild rule (before, after).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ListChange {
    pub step: u64,
    pub skin: (f64, f64),
    pub rebuild: (RebuildRule, RebuildRule),
}

/// Wall-clock seconds spent in each stage.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct StageTimers {
    pub neighbor: f64,
    pub contacts: f64,
    pub integrate: f64,
    pub other: f64,
    /// Fused steps whose contact pass ran on one block, and on the whole pool
    /// ([`BlockChooser`]).
    #[serde(default)]
    pub steps_on_one_block: u64,
    #[serde(default)]
    pub steps_on_pool: u64,
    /// Listed pairs of the fused passes, and those their distance tests saw (the near pairs,
    /// [`crate::engine::contact::near`]), summed over passes.
    #[serde(default)]
    pub pairs_listed: u64,
    #[serde(default)]
    pub pairs_tested: u64,
}

/// Everything the solver carries from step to step (what a checkpoint holds).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SolverState {
    pub step: u64,
    pub sys: System,
    pub nlist: NeighborList,
    pub history: ContactHistory,
    /// Sphere index of each sphere id.
    pub index_of_id: Vec<u32>,
    /// Force the flow exerted on the base and plate during the last step [mg].
    pub base_force: V3,
}

impl SolverState {
    /// [`System::check`], and the id → index map the inverse of the spheres' ids.
    pub fn check(&self) -> Result<(), String> {
        self.sys.check()?;
        let ids = &self.sys.spheres.id;
        if self.index_of_id.len() != ids.len()
            || ids
                .iter()
                .enumerate()
                .any(|(k, &id)| self.index_of_id[id as usize] as usize != k)
        {
            return Err("the sphere index of each id does not match the ids".into());
        }
        Ok(())
    }
}

/// The time stepper.
pub struct Solver {
    /// The run's configuration, read by the layers above (the run driver, the recorder) through
    /// [`Solver::cfg`] and changed after the solver is built only by [`Solver::change_list`]
    /// (its `[neighbor]`); the step itself reads only `params`.
    cfg: Config,
    pub st: SolverState,
    /// A change of the list made by [`Solver::change_list`] that the run driver has not yet
    /// recorded (`neighbor_changes.csv`, a checkpoint); it takes it.
    pub list_change: Option<ListChange>,
    /// The step's parameters, built and checked once in [`Solver::from_state`].
    params: StepParams,
    pub timers: StageTimers,
    /// Per-pair force on the first sphere, from the last force evaluation [mg].
    pub pair_force: Vec<V3>,
    /// Per-pair n × F_t (torque on i is −R_i of it) [mg].
    pub pair_w: Vec<V3>,
    /// Whether pair k touched in the last force evaluation.
    pub pair_touch: Vec<bool>,
    /// The spheres that can reach the plate before the next rebuild (mobile, centre below
    /// R + skin), ascending; refreshed at each rebuild.
    wall_list: Vec<u32>,
    /// Force from the plate on each sphere of `wall_list` [mg].
    wall_force: Vec<V3>,
    /// The second buffer of sphere positions and velocities for the fused pass (frozen spheres
    /// as in the first; refreshed at each rebuild).
    pos_next: Vec<crate::engine::state::Pos>,
    kin_next: Vec<crate::engine::state::Kin>,
    /// The worker team of the fused pass, one member per thread of the current rayon pool.
    team: Option<Team>,
    /// The block cut of the fused pass for the current list and thread count.
    plan: Option<kernel::BlockPlan>,
    /// The pairs the fused pass's distance test must see at the current closing bound
    /// ([`crate::engine::contact::near`]).
    near: NearCache,
    /// Test every listed pair in the fused passes (for A/B measurements and the test that the
    /// near pairs keep the bits; see [`Solver::set_all_pairs`]).
    all_pairs: bool,
    /// How many blocks the contact pass runs on between rebuilds (all the pool's threads, or
    /// one where one has been measured faster: another job holding a core).
    chooser: BlockChooser,
    /// Whether spherical bodies' `x`, `v`, `omega` lag their spheres' (after fused passes).
    bodies_stale: bool,
    /// Keep per-pair forces in the next step even on one thread (for stresses and contact records).
    pub keep_pair_forces: bool,
    /// Whether `pair_force`/`pair_w`/`pair_touch` hold the last evaluation.
    pub pair_forces_valid: bool,
    /// Indices of the frozen spheres (base force), refreshed at each rebuild.
    frozen_spheres: Vec<u32>,
    /// The next step's first half, done by [`Solver::step_fused`]: (max squared displacement,
    /// first non-finite sphere).
    prestep: Option<(f64, Option<usize>)>,
}

impl Solver {
    /// A solver for a prepared system; builds the neighbour list and the forces at t = 0.
    pub fn new(cfg: Config, sys: System) -> Result<Solver, SolverError> {
        let n_spheres = sys.n_spheres();
        let index_of_id: Vec<u32> = {
            let mut v = vec![0u32; n_spheres];
            for (k, &id) in sys.spheres.id.iter().enumerate() {
                v[id as usize] = k as u32;
            }
            v
        };
        let st = SolverState {
            step: 0,
            sys,
            nlist: NeighborList::new(cfg.neighbor.skin),
            history: ContactHistory::default(),
            index_of_id,
            base_force: [0.0; 3],
        };
        Solver::continue_with(cfg, st)
    }

    /// A solver for a saved state under a new configuration (a new inclination, new velocities:
    /// the next stage of a preparation protocol). Unlike [`Solver::from_state`] the neighbour list
    /// is rebuilt and the forces at the current step are evaluated again under `cfg` (the
    /// contact springs are kept), so the first half kick already uses the new gravity.
    pub fn continue_with(cfg: Config, st: SolverState) -> Result<Solver, SolverError> {
        let mut st = st;
        // the new trajectory's skin and rule (a resumed one keeps its list's); the rebuild below
        // measures its flow reference
        st.nlist.skin = cfg.neighbor.skin;
        st.nlist.drift.rule = cfg.neighbor.rebuild;
        let mut s = Solver::from_state(cfg, st)?;
        // (again: `from_state` gives a list without its reference the displacement rule)
        s.st.nlist.drift.rule = s.cfg.neighbor.rebuild;
        let pos_step = s.st.step;
        s.rebuild(pos_step);
        s.keep_pair_forces = true;
        s.compute_forces(false)?;
        integrate::final_integrate(&mut s.st.sys, s.params.dt, s.params.gravity, false);
        Ok(s)
    }

    /// A solver continuing exactly from a saved state (forces and lists included).
    pub fn from_state(cfg: Config, st: SolverState) -> Result<Solver, SolverError> {
        st.check().map_err(SolverError::BadState)?;
        let params = StepParams::new(&cfg, &st.sys.species)?;
        let np = st.nlist.n_pairs();
        let frozen = frozen_list(&st.sys);
        assert_species_in_table(&st.sys, &params.damping);
        let wall_list = wall_candidates(&st.sys, st.nlist.skin);
        let mut st = st;
        let n_spheres = st.sys.n_spheres();
        if !st.nlist.validate(n_spheres) || st.history.shear.len() != st.nlist.n_pairs() {
            // a damaged list cannot be trusted: rebuild it at the first step
            st.nlist = NeighborList::new(cfg.neighbor.skin);
            st.nlist.drift.rule = cfg.neighbor.rebuild;
            st.history = ContactHistory::default();
        }
        if st.nlist.drift().rule != cfg.neighbor.rebuild && !st.nlist.x_build().is_empty() {
            // a state first saved in format 2 keeps the rule it was written under
            log::info!(
                "the saved state continues with neighbor.rebuild = \"{}\", the rule its \
                 trajectory was made with (bit-identical continuation), not the configuration's \
                 \"{}\"",
                st.nlist.drift().rule.name(),
                cfg.neighbor.rebuild.name()
            );
        }
        let (pos_next, kin_next) = (st.sys.spheres.pos.clone(), st.sys.spheres.kin.clone());
        Ok(Solver {
            pos_next,
            kin_next,
            team: None,
            plan: None,
            near: NearCache::default(),
            all_pairs: false,
            chooser: BlockChooser::new(rayon::current_num_threads(), n_spheres),
            bodies_stale: false,
            cfg,
            st,
            list_change: None,
            params,
            timers: StageTimers::default(),
            pair_force: vec![[0.0; 3]; np],
            pair_w: vec![[0.0; 3]; np],
            pair_touch: vec![false; np],
            keep_pair_forces: false,
            pair_forces_valid: false,
            frozen_spheres: frozen,
            prestep: None,
            wall_force: vec![[0.0; 3]; wall_list.len()],
            wall_list,
        })
    }

    pub fn sys(&self) -> &System {
        &self.st.sys
    }

    pub fn step_count(&self) -> u64 {
        self.st.step
    }

    /// The run's configuration.
    pub fn cfg(&self) -> &Config {
        &self.cfg
    }

    /// The step's parameters (time step, gravity, law, damping, skin).
    pub fn params(&self) -> &StepParams {
        &self.params
    }

    /// Time step [√(d/g)].
    pub fn dt(&self) -> f64 {
        self.params.dt
    }

    /// Simulation time t = step · dt [√(d/g)].
    pub fn time(&self) -> f64 {
        self.st.step as f64 * self.params.dt
    }

    /// Rebuild the neighbour list: wrap bodies into the box, re-sort by cell every
    /// `neighbor.sort_every` builds, and carry the contact springs over by sphere id.
    /// `pos_step` is the step of the current positions (the flow reference's time origin).
    pub fn rebuild(&mut self, pos_step: u64) {
        if let Some(team) = &self.team {
            team.rest(); // the rebuild runs on the rayon pool
        }
        self.sync_bodies();
        self.near.forget(); // the flags come again from the springs
        let st = &mut self.st;
        st.sys.wrap();
        let sort_every = self.params.sort_every;
        let old_index = st.index_of_id.clone();
        if sort_every > 0 && st.nlist.builds.is_multiple_of(sort_every) {
            sort_bodies_by_cell(&mut st.sys, self.params.skin);
            for (k, &id) in st.sys.spheres.id.iter().enumerate() {
                st.index_of_id[id as usize] = k as u32;
            }
        }
        st.sys.update_spheres(None);
        let old_list = std::mem::take(&mut st.nlist);
        let mut new_list = NeighborList::new(old_list.skin);
        new_list.builds = old_list.builds;
        new_list.build(&st.sys.spheres, &st.sys.sim_box);
        new_list.set_drift(build_drift(
            old_list.drift().rule,
            &st.sys.spheres,
            new_list.skin,
            pos_step,
        ));
        st.history = st
            .history
            .transfer(&old_list, &old_index, &new_list, &st.sys.spheres.id);
        st.nlist = new_list;
        let np = st.nlist.n_pairs();
        self.pair_force.resize(np, [0.0; 3]);
        self.pair_w.resize(np, [0.0; 3]);
        self.pair_touch.resize(np, false);
        self.frozen_spheres = frozen_list(&st.sys);
        assert_species_in_table(&st.sys, &self.params.damping);
        self.wall_list = wall_candidates(&st.sys, st.nlist.skin);
        self.wall_force = vec![[0.0; 3]; self.wall_list.len()];
        self.pos_next.clone_from(&st.sys.spheres.pos);
        self.kin_next.clone_from(&st.sys.spheres.kin);
    }

    /// Give the Verlet list the skin and rule of `choice` (the list's own where it names none)
    /// on a synchronised state, as a resumed run asked to does: the list is rebuilt at once at
    /// the current positions, the springs carried over, and the configuration records the new
    /// settings (its `[neighbor]` then names the rule the list follows, also where a state
    /// first saved in format 2 followed another). Returns what changed, also kept in
    /// [`Solver::list_change`] for the run driver, or `None` where the list has these settings
    /// already (it is then left as it is, bit for bit). Only `[neighbor]` is checked here: the
    /// caller checks the whole configuration with the new skin (the box must hold it).
    pub fn change_list(&mut self, choice: ListChoice) -> Result<Option<ListChange>, ConfigError> {
        debug_assert!(self.is_synced(), "the list changes between steps");
        let list = &self.st.nlist;
        let from = (list.skin, list.drift().rule);
        let mut neighbor = self.cfg.neighbor.clone();
        neighbor.skin = from.0;
        neighbor.rebuild = from.1;
        choice.apply(&mut neighbor);
        neighbor.check()?;
        let to = (neighbor.skin, neighbor.rebuild);
        if to == from {
            return Ok(None);
        }
        self.cfg.neighbor = neighbor;
        self.params.skin = to.0;
        let list = &mut self.st.nlist;
        list.skin = to.0;
        list.drift.rule = to.1;
        // built now, not marked for the next step: a checkpoint of this state then holds the
        // new list and its springs (one without build positions would be read as damaged)
        self.rebuild(self.st.step);
        // the forces of this state stay valid (every touching pair is in both lists), the
        // per-pair ones are of the old list's pairs
        self.pair_forces_valid = false;
        let change = ListChange {
            step: self.st.step,
            skin: (from.0, to.0),
            rebuild: (from.1, to.1),
        };
        self.list_change = Some(change);
        Ok(Some(change))
    }

    /// Whether the fused passes test every listed pair (`true`) or only the near pairs
    /// ([`crate::engine::contact::near`], the default). The trajectory is the same bit for bit;
    /// only the work differs.
    pub fn set_all_pairs(&mut self, all: bool) {
        self.all_pairs = all;
    }

    /// Advance one step; afterwards the state is synchronised (positions and velocities at the
    /// same time), as outputs and checkpoints need.
    pub fn step(&mut self) -> Result<(), SolverError> {
        self.advance(false)
    }

    /// Advance one step and already begin the next one (its first half kick, drift and sphere
    /// update) in the same pass over memory. The trajectory is bit-identical to [`Solver::step`];
    /// the state in between is not synchronised, so no output may read it until a plain `step`.
    pub fn step_fused(&mut self) -> Result<(), SolverError> {
        self.advance(true)
    }

    /// Whether the state is synchronised (no fused half step pending).
    pub fn is_synced(&self) -> bool {
        self.prestep.is_none()
    }

    fn advance(&mut self, fuse: bool) -> Result<(), SolverError> {
        let t0 = Instant::now();
        let (d2, bad) = match self.prestep.take() {
            Some(p) => p,
            None => {
                integrate::initial_integrate(&mut self.st.sys, self.params.dt);
                // an invalidated list (no build positions) is rebuilt below in any case
                let build = self.st.nlist.build_ref(self.st.step + 1, self.params.dt);
                self.st.sys.update_spheres(build)
            }
        };
        let t1 = Instant::now();
        self.timers.integrate += (t1 - t0).as_secs_f64();
        if let Some(s) = bad {
            return Err(SolverError::NonFinite {
                step: self.st.step + 1,
                body: self.body_id_of_sphere(s),
            });
        }
        let fused = fuse && !self.keep_pair_forces;
        let rebuild = self
            .st
            .nlist
            .needs_rebuild(d2, self.st.step + 1, self.params.dt);
        if !fused || rebuild {
            self.sync_bodies();
        }
        let t2 = Instant::now();
        self.timers.other += (t2 - t1).as_secs_f64();
        if rebuild {
            // the positions are those of the step about to be evaluated
            self.rebuild(self.st.step + 1);
            self.check_escape(self.st.step + 1)?;
            // a new list has closed no gap yet
            self.near.set_bound(self.st.step + 1, 0.0);
        } else {
            let b = self
                .st
                .nlist
                .closing_bound(d2, self.st.step + 1, self.params.dt);
            self.near.set_bound(self.st.step + 1, b);
        }
        let t3 = Instant::now();
        self.timers.neighbor += (t3 - t2).as_secs_f64();
        self.st.step += 1;
        if fused {
            let r = self.fused_pass();
            self.timers.contacts += t3.elapsed().as_secs_f64();
            return r;
        }
        self.compute_forces(true)?;
        let t4 = Instant::now();
        self.timers.contacts += (t4 - t3).as_secs_f64();
        if fuse {
            let build = self.st.nlist.build_ref(self.st.step + 1, self.params.dt);
            self.prestep = Some(integrate::fused_final_initial(
                &mut self.st.sys,
                self.params.dt,
                self.params.gravity,
                build.expect("a step runs on a built list"),
            ));
        } else {
            integrate::final_integrate(&mut self.st.sys, self.params.dt, self.params.gravity, true);
        }
        self.timers.integrate += t4.elapsed().as_secs_f64();
        Ok(())
    }

    fn body_id_of_sphere(&self, s: usize) -> u32 {
        self.st.sys.bodies.id[self.st.sys.spheres.body[s] as usize]
    }

    /// A mobile body below the plate by more than its size, or above `chute.escape_height`.
    pub fn check_escape(&self, step: u64) -> Result<(), SolverError> {
        let sys = &self.st.sys;
        for b in 0..sys.n_bodies() {
            let s = &sys.species[sys.bodies.species[b] as usize];
            if s.frozen {
                continue;
            }
            let y = sys.bodies.x[b][1];
            let lo = -2.0 * s.bounding_radius() - 1.0;
            if y < lo || y > self.params.escape_height || !y.is_finite() {
                return Err(SolverError::Escaped {
                    step,
                    body: sys.bodies.id[b],
                    y,
                    where_: if y > self.params.escape_height {
                        format!("above chute.escape_height = {}", self.params.escape_height)
                    } else {
                        "below the base plate".into()
                    },
                });
            }
        }
        Ok(())
    }

    /// Contact forces and torques on every sphere (pairs, then the plate) and the base force.
    /// The pair loop gives the same bits for any number of threads ([`crate::engine::contact::kernel`]).
    pub fn compute_forces(&mut self, update_history: bool) -> Result<(), SolverError> {
        let store = self.keep_pair_forces;
        self.keep_pair_forces = false;
        self.pair_forces_valid = store;
        let blocks = self.blocks();
        let excess = self.forces(update_history, store, blocks);
        if excess > 0.0 {
            return Err(self.overlap_error(self.params.max_overlap));
        }
        self.wall_forces(update_history);
        self.base_force();
        Ok(())
    }

    /// The pair with the largest overlap over its smaller diameter.
    fn overlap_error(&self, limit: f64) -> SolverError {
        let st = &self.st;
        let sp = &st.sys.spheres;
        let nl = &st.nlist;
        let ratio = |k: usize| {
            let (ki, kj) = (
                &sp.pos[nl.pair_i[k] as usize],
                &sp.pos[nl.pair_j[k] as usize],
            );
            let d = vec3::norm(vec3::sub(vec3::sub(ki.x, kj.x), nl.shift(k)));
            (ki.r + kj.r - d) / (2.0 * ki.r.min(kj.r))
        };
        let (k, overlap) = (0..nl.n_pairs())
            .map(|k| (k, ratio(k)))
            .fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a });
        let (i, j) = (nl.pair_i[k] as usize, nl.pair_j[k] as usize);
        SolverError::Overlap {
            step: st.step,
            body_a: st.sys.bodies.id[sp.body[i] as usize],
            body_b: st.sys.bodies.id[sp.body[j] as usize],
            overlap,
            limit,
        }
    }

    /// The fused step ([`crate::engine::fused`]): contact and plate forces, each body's second half kick
    /// and the next step's first half (kick, drift, sphere update) in one pass; then the base
    /// force. Bit-identical to `compute_forces` + `fused_final_initial`.
    fn fused_pass(&mut self) -> Result<(), SolverError> {
        self.pair_forces_valid = false;
        let blocks = self.blocks();
        if blocks == 1 {
            self.timers.steps_on_one_block += 1;
        } else {
            self.timers.steps_on_pool += 1;
        }
        // timed for the chooser only where there is a choice
        let t0 = (self.chooser.pool() > 1).then(Instant::now);
        self.prepare_fused_pass(blocks);
        // One block updates in place (a sphere's row is its last reader); several blocks read
        // each other's boundary spheres, so the new state goes to the second buffer.
        let in_place = blocks == 1;
        let (excess, acc) = self.fused_accumulate(blocks, in_place);
        if let Some(t0) = t0 {
            self.chooser.record(blocks, t0.elapsed().as_secs_f64());
        }
        if excess > 0.0 {
            return Err(self.overlap_error(self.params.max_overlap));
        }
        self.finish_fused_pass(in_place, (acc.d2, acc.bad));
        Ok(())
    }

    /// Where the worker team's time went in the threaded contact passes so far [s]
    /// ([`kernel::TeamTotals`]); `None` before any threaded pass.
    pub fn team_seconds(&self) -> Option<kernel::TeamSeconds> {
        self.plan.as_ref().map(|p| p.totals().seconds())
    }

    /// Replaces the chooser of the block count (e.g. [`BlockChooser::alternating`] in tests).
    pub fn set_block_chooser(&mut self, chooser: BlockChooser) {
        self.chooser = chooser;
    }

    /// The block count of this step's contact pass ([`BlockChooser`]; a new chooser when the
    /// pool's size changed, e.g. a solver moved to another pool). On one block the team's
    /// helpers park rather than wait for a job.
    fn blocks(&mut self) -> usize {
        let pool = rayon::current_num_threads();
        if self.chooser.pool() != pool {
            self.chooser = BlockChooser::new(pool, self.st.sys.n_spheres());
        }
        let blocks = self.chooser.blocks();
        if blocks == 1 {
            if let Some(team) = &self.team {
                team.rest();
            }
        }
        blocks
    }

    /// Before a fused pass on `blocks` threads: a worker team of that size, the live flags of
    /// the contact springs, and second sphere buffers of the current length.
    #[inline]
    fn prepare_fused_pass(&mut self, blocks: usize) {
        if blocks > 1 && self.team.as_ref().map(Team::size) != Some(blocks) {
            self.team = Some(Team::new(blocks));
        }
        let st = &mut self.st;
        st.history.sync_live();
        let ns = st.sys.n_spheres();
        if self.pos_next.len() != ns || self.kin_next.len() != ns {
            self.pos_next.clone_from(&st.sys.spheres.pos);
            self.kin_next.clone_from(&st.sys.spheres.kin);
        }
        assert!(st.nlist.x_build.len() == ns);
    }

    /// The fused pass itself ([`kernel::accumulate_with`] with a [`StepFinish`]), writing the new
    /// sphere state in place or (`!in_place`) to the second buffers. Returns the largest overlap
    /// excess over `run.max_overlap` and the accumulator (largest squared displacement since the
    /// build, first non-finite sphere).
    #[inline]
    fn fused_accumulate(&mut self, blocks: usize, in_place: bool) -> (f64, Acc) {
        let st = &mut self.st;
        let ns = st.sys.n_spheres();
        let sys = &mut st.sys;
        let sp = &mut sys.spheres;
        let b = &mut sys.bodies;
        let wall_shear = sp.wall_shear.as_mut_ptr();
        let (pos, kin) = (sp.pos.as_mut_ptr(), sp.kin.as_mut_ptr());
        let (dst, kin_dst) = if in_place {
            (pos, kin)
        } else {
            (self.pos_next.as_mut_ptr(), self.kin_next.as_mut_ptr())
        };
        // SAFETY: both arrays hold `ns` entries and outlive the pass.
        let (pos_view, kin_view) = unsafe { (View::from_raw(pos, ns), View::from_raw(kin, ns)) };
        let build = st.nlist.build_ref(st.step + 1, self.params.dt);
        let ptrs = body_ptrs(b, (pos, dst), (kin, kin_dst), build.expect("a built list"));
        let fin = StepFinish {
            species: &sys.species,
            body: &sp.body,
            body_species: &b.species,
            first_sphere: &b.first_sphere,
            pos: pos_view,
            kin: kin_view,
            ptrs,
            plate: plate_contacts(
                &self.params,
                &self.wall_list,
                &mut self.wall_force,
                wall_shear,
            ),
            dt: self.params.dt,
            gravity: self.params.gravity,
        };
        let near = if self.all_pairs {
            self.near.retire(&st.nlist, &mut st.history.live);
            None
        } else {
            self.near
                .prepare(&st.nlist, &sp.pos, &mut st.history.live, st.step)
        };
        self.timers.pairs_listed += st.nlist.n_pairs() as u64;
        self.timers.pairs_tested +=
            near.as_ref().map_or(st.nlist.n_pairs(), |n| n.list.len()) as u64;
        let (near, live) = match near {
            Some(np) => (Some(&np.list), &mut np.live),
            None => (None, &mut st.history.live),
        };
        let inp = Inputs {
            law: self.params.law,
            damping: &self.params.damping,
            nl: &st.nlist,
            near,
            pos: pos_view,
            kin: kin_view,
            dt: self.params.dt,
            update: true,
            overlap_limit: self.params.max_overlap,
        };
        let out = Outputs {
            f: &mut sp.f,
            t: &mut sp.t,
            shear: &mut st.history.shear,
            live,
            store: None,
        };
        let team = if blocks > 1 { self.team.as_ref() } else { None };
        refresh_block_plan(&mut self.plan, &st.nlist, ns, blocks, &sp.body);
        self.bodies_stale = true;
        kernel::accumulate_with(&inp, out, &fin, blocks, team, self.plan.as_ref())
    }

    /// After a successful fused pass: the second buffers become the current sphere state (unless
    /// `in_place`), the base force, zero contact forces on frozen spheres, and the next step's
    /// first half recorded as done (`prestep`: largest squared displacement, first non-finite
    /// sphere).
    #[inline]
    fn finish_fused_pass(&mut self, in_place: bool, prestep: (f64, Option<usize>)) {
        if !in_place {
            let sp = &mut self.st.sys.spheres;
            std::mem::swap(&mut sp.pos, &mut self.pos_next);
            std::mem::swap(&mut sp.kin, &mut self.kin_next);
        }
        self.base_force();
        let sp = &mut self.st.sys.spheres;
        for &k in &self.frozen_spheres {
            sp.f[k as usize] = [0.0; 3];
            sp.t[k as usize] = [0.0; 3];
        }
        self.prestep = Some(prestep);
    }

    /// Copy the state of spherical bodies back from their spheres after fused passes (exact
    /// copies: the sphere holds the body's position, velocity and angular velocity). Plain steps
    /// and rebuilds do it themselves; call it before reading the bodies after a failed fused step.
    pub fn sync_bodies(&mut self) {
        if !self.bodies_stale {
            return;
        }
        self.bodies_stale = false;
        let sys = &mut self.st.sys;
        let species = &sys.species;
        let sp = &sys.spheres;
        let b = &mut sys.bodies;
        (
            &mut b.x,
            &mut b.v,
            &mut b.omega,
            &b.species,
            &b.first_sphere,
        )
            .into_par_iter()
            .with_min_len(4096)
            .for_each(|(x, v, om, &s, &f0)| {
                let s = &species[s as usize];
                if s.spherical && !s.frozen {
                    let k = f0 as usize;
                    *x = sp.pos[k].x;
                    *v = sp.kin[k].v;
                    *om = sp.kin[k].w;
                }
            });
    }

    /// The sphere–sphere forces ([`crate::engine::contact::kernel`]): one block per thread. Returns the
    /// largest overlap excess over `run.max_overlap` (positive: a blow-up).
    fn forces(&mut self, update: bool, store: bool, blocks: usize) -> f64 {
        let st = &mut self.st;
        let sp = &mut st.sys.spheres;
        st.history.sync_live();
        self.near.retire(&st.nlist, &mut st.history.live);
        let inp = Inputs {
            law: self.params.law,
            damping: &self.params.damping,
            nl: &st.nlist,
            near: None,
            pos: View::new(&sp.pos),
            kin: View::new(&sp.kin),
            dt: self.params.dt,
            update,
            overlap_limit: self.params.max_overlap,
        };
        let store = if store {
            Some(PairStore {
                touch: &mut self.pair_touch,
                force: &mut self.pair_force,
                w: &mut self.pair_w,
            })
        } else {
            None
        };
        let out = Outputs {
            f: &mut sp.f,
            t: &mut sp.t,
            shear: &mut st.history.shear,
            live: &mut st.history.live,
            store,
        };
        kernel::accumulate(&inp, out, blocks)
    }

    /// The flat plate at y = 0 (same law, m_eff = body mass), added last to each sphere of
    /// `wall_list` (no other sphere can reach the plate before the next rebuild, and their plate
    /// springs are zero). The spheres are independent; the loop is serial because they are few.
    fn wall_forces(&mut self, update: bool) {
        if !self.params.wall {
            return;
        }
        let sp = &mut self.st.sys.spheres;
        let (dt, law, damping) = (self.params.dt, self.params.law, &self.params.damping);
        for (&i, wf) in self.wall_list.iter().zip(self.wall_force.iter_mut()) {
            let i = i as usize;
            match plate_pair(
                &law,
                damping,
                &sp.pos[i],
                &sp.kin[i],
                &mut sp.wall_shear[i],
                dt,
                update,
            ) {
                Some((ff, ww)) => {
                    *wf = ff;
                    sp.f[i] = vec3::add(sp.f[i], ff);
                    sp.t[i] = vec3::sub(sp.t[i], vec3::scale(ww, sp.pos[i].r));
                }
                None => *wf = [0.0; 3],
            }
        }
    }

    /// The force the flow exerts on the base: the frozen spheres' contact forces, then the plate's
    /// reaction, each in index order.
    fn base_force(&mut self) {
        let sps = &self.st.sys.spheres;
        let mut base = [0.0; 3];
        for &p in &self.frozen_spheres {
            base = vec3::add(base, sps.f[p as usize]);
        }
        if self.params.wall {
            for wf in &self.wall_force {
                base = vec3::sub(base, *wf);
            }
        }
        self.st.base_force = base;
    }

    /// Calls `visit(b, σ_b)` with each body's share ½ Σ F_ij ⊗ x_ij of the contact virial
    /// (row-major 3×3, mg·d; x_ij the centroid separation, minimum image), from the last force
    /// evaluation (call [`Solver::request_pair_forces`] before the step), bodies in memory order, in one pass over the spheres
    /// and their pairs: no per-sphere or per-body array is built. Each body sums its spheres'
    /// shares in sphere order.
    pub fn for_each_body_contact_stress(&self, mut visit: impl FnMut(usize, [f64; 9])) {
        let sys = &self.st.sys;
        for b in 0..sys.n_bodies() {
            let mut s = [0.0; 9];
            for p in sys.sphere_range(b) {
                let sp = self.sphere_contact_stress(p);
                for c in 0..9 {
                    s[c] += sp[c];
                }
            }
            visit(b, s);
        }
    }

    /// Sphere `p`'s share ½ Σ_k F_k ⊗ x_k of the contact virial over its touching pairs (its
    /// own row of the list, then the pairs that list it second) [mg·d].
    fn sphere_contact_stress(&self, p: usize) -> [f64; 9] {
        let sys = &self.st.sys;
        let nl = &self.st.nlist;
        let sp = &sys.spheres;
        let mut s = [0.0; 9];
        let bp = sp.body[p] as usize;
        let mut add = |f: V3, xij: V3| {
            for a in 0..3 {
                for c in 0..3 {
                    s[3 * a + c] += 0.5 * f[a] * xij[c];
                }
            }
        };
        for k in nl.row_start[p] as usize..nl.row_start[p + 1] as usize {
            if !self.pair_touch[k] {
                continue;
            }
            let f = self.pair_force[k];
            let bj = sp.body[nl.pair_j[k] as usize] as usize;
            let xij = vec3::sub(vec3::sub(sys.bodies.x[bp], sys.bodies.x[bj]), nl.shift(k));
            add(f, xij);
        }
        for &k in &nl.trans_pair[nl.trans_start[p] as usize..nl.trans_start[p + 1] as usize] {
            let k = k as usize;
            if !self.pair_touch[k] {
                continue;
            }
            let f = self.pair_force[k];
            let bi = sp.body[nl.pair_i[k] as usize] as usize;
            // force on p is −f; branch x_p − x_i = −(x_i − x_p − shift) ...
            let xji = vec3::sub(vec3::sub(sys.bodies.x[bi], sys.bodies.x[bp]), nl.shift(k));
            add(f, xji); // (−f) ⊗ (−x) = f ⊗ x
        }
        s
    }

    /// Keep the per-pair forces of the next step (needed for stresses on one thread).
    pub fn request_pair_forces(&mut self) {
        self.keep_pair_forces = true;
    }

    /// Sphere-steps and body-steps of the mobile system per step.
    pub fn counts(&self) -> (usize, usize) {
        let sys = &self.st.sys;
        let mobile_spheres = sys.spheres.kin.iter().filter(|k| k.frozen == 0).count();
        (sys.n_mobile(), mobile_spheres)
    }
}

/// Raw pointers into the body arrays and the sphere buffers for the fused pass: positions read
/// from `pos.0` and written to `pos.1`, velocities likewise (`kin`), displacements measured from
/// the build reference `build`.
#[inline]
fn body_ptrs(
    b: &mut Bodies,
    pos: (*mut Pos, *mut Pos),
    kin: (*mut Kin, *mut Kin),
    build: BuildRef<'_>,
) -> BodyPtrs {
    BodyPtrs {
        v: b.v.as_mut_ptr(),
        l: b.l.as_mut_ptr(),
        omega: b.omega.as_mut_ptr(),
        x: b.x.as_mut_ptr(),
        q: b.q.as_mut_ptr(),
        src: pos.0,
        dst: pos.1,
        kin: kin.1,
        kin_src: kin.0,
        x_build: build.x.as_ptr(),
        u_build: build.u.as_ptr(),
        tau: build.tau,
    }
}

/// The plate contacts of the fused pass (when the plate is on): the candidates `list`, their
/// plate forces [mg] and the per-sphere plate springs `shear` [d], springs updated.
#[inline]
fn plate_contacts<'a>(
    params: &'a StepParams,
    list: &'a [u32],
    force: &mut [V3],
    shear: *mut V3,
) -> Option<Plate<'a>> {
    if params.wall {
        Some(Plate {
            law: params.law,
            damping: &params.damping,
            list,
            force: force.as_mut_ptr(),
            shear,
            update: true,
        })
    } else {
        None
    }
}

/// Keep the block cut of the fused pass if it fits the list and `blocks`, else cut again
/// (from the old one, bodies kept whole).
#[inline]
fn refresh_block_plan(
    plan: &mut Option<kernel::BlockPlan>,
    nl: &NeighborList,
    ns: usize,
    blocks: usize,
    body: &[u32],
) {
    if blocks > 1 && !plan.as_ref().is_some_and(|p| p.fits(nl, blocks)) {
        *plan = Some(kernel::BlockPlan::new(
            nl,
            ns,
            blocks,
            Some(body),
            plan.as_ref(),
        ));
    }
}

/// Every sphere's species is one of the damping table's (checked when a state is taken and at
/// each rebuild, rather than at every step of the contact loop).
fn assert_species_in_table(sys: &System, damping: &DampingTable) {
    assert!(
        sys.spheres
            .kin
            .iter()
            .all(|k| (k.sp as usize) < damping.n_species),
        "a sphere's species is outside the damping table"
    );
}

/// Mobile spheres whose centre is below R + skin: both rebuild rules keep every sphere's |Δy|
/// below skin/2 from its build position (the flow rule bounds the deviation e ≥ |Δy|), so no
/// other sphere can touch the plate before the next build.
fn wall_candidates(sys: &System, skin: f64) -> Vec<u32> {
    let sp = &sys.spheres;
    (0..sys.n_spheres() as u32)
        .filter(|&k| {
            let (p, kin) = (&sp.pos[k as usize], &sp.kin[k as usize]);
            kin.frozen == 0 && p.x[1] < p.r + skin
        })
        .collect()
}

fn frozen_list(sys: &System) -> Vec<u32> {
    (0..sys.n_spheres() as u32)
        .filter(|&k| sys.spheres.frozen(k as usize))
        .collect()
}

/// Reorder bodies by the cell of their centre (y-major, then z, then x; ties by id) for memory
/// locality of the neighbour list.
pub fn sort_bodies_by_cell(sys: &mut System, skin: f64) {
    let rmax = sys.spheres.pos.iter().map(|k| k.r).fold(0.0, f64::max);
    let grid =
        crate::engine::neighbor::CellGrid::new(&sys.bodies.x, &sys.sim_box, 2.0 * rmax + skin);
    let mut keys: Vec<(usize, u32, usize)> = (0..sys.n_bodies())
        .map(|b| {
            let (cx, cy, cz) = grid.cell_of(sys.bodies.x[b]);
            (grid.index(cx, cy, cz), sys.bodies.id[b], b)
        })
        .collect();
    keys.sort_unstable();
    let order: Vec<usize> = keys.into_iter().map(|k| k.2).collect();
    sys.permute_bodies(&order);
}

/// The flow reference of a build from the spheres' current state under `rule`
/// ([`BuildDrift::measure`]); `pos_step` is the step of these positions.
fn build_drift(rule: RebuildRule, sp: &Spheres, skin: f64, pos_step: u64) -> BuildDrift {
    let r_max = sp.pos.iter().map(|p| p.r).fold(0.0, f64::max);
    let states = sp
        .pos
        .iter()
        .zip(&sp.kin)
        .map(|(p, k)| (p.x[1], k.v[0], k.frozen != 0));
    BuildDrift::measure(rule, states, r_max, skin, pos_step)
}
