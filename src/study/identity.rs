//! The identity of a study directory, `DIR/study.toml`: what fixes the study's numbers (case,
//! scale, box, time scale, sampling, seed and every duration). Written by serde as TOML when the
//! study starts and compared on every resume, so that a directory is never continued with other
//! settings. Directories written before this file was TOML (Rust debug text such as
//! `box = Some(6.0)`) are still recognised.

use serde::{Deserialize, Serialize};

use super::case::StudyOptions;
use super::protocol::ProtocolTimes;

/// The contents of `study.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyIdentity {
    /// Case name in capitals (EV1–4, VV1–4, SS1–4).
    pub case: String,
    /// Geometric scale s.
    pub scale: f64,
    /// Box side L_x = L_z [d] where one was given instead of 20·s.
    #[serde(rename = "box", default, skip_serializing_if = "Option::is_none")]
    pub box_side: Option<f64>,
    /// Factor of every duration.
    pub time_scale: f64,
    /// A frame every this many steps.
    pub sample_every: u64,
    /// Seed of the lattices and velocities.
    pub seed: u64,
    /// The durations in use [√(d/g)] and the settling threshold [mgd].
    pub times: ProtocolTimes,
}

impl StudyIdentity {
    /// The identity of a study run with `opts`.
    pub fn of(opts: &StudyOptions) -> StudyIdentity {
        StudyIdentity {
            case: opts.case.to_ascii_uppercase(),
            scale: opts.scale,
            box_side: opts.box_side,
            time_scale: opts.time_factor(),
            sample_every: opts.sample_every,
            seed: opts.seed,
            times: opts.final_times(),
        }
    }

    /// The TOML text of `study.toml`.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("plain numbers and strings serialise")
    }

    /// Whether `text` (a `study.toml` found on disk) names this identity, in today's TOML or in
    /// one of the two earlier debug-text forms.
    pub fn matches(&self, text: &str) -> bool {
        self.compare(text) == IdentityMatch::Same
    }

    /// How `text` (a `study.toml` found on disk) stands to this identity: the same study, the
    /// same study revised (another steadiness window, a longer graded run or longest run-in),
    /// the same study cut short (refused), or another study.
    pub fn compare(&self, text: &str) -> IdentityMatch {
        match toml::from_str::<StudyIdentity>(text) {
            Ok(found) if found == *self => IdentityMatch::Same,
            Ok(found) => match self.revised_from(&found.times) {
                Some((adjusted, m)) if adjusted == found => m,
                _ => IdentityMatch::Other,
            },
            Err(_) if text == self.debug_text() || text == self.debug_text_before_guard() => {
                IdentityMatch::Same
            }
            Err(_) => match debug_times(text).and_then(|t| self.revised_from(&t)) {
                Some((adjusted, m)) if adjusted.debug_text() == text => m,
                _ => IdentityMatch::Other,
            },
        }
    }

    /// This identity with the revisable durations of `found` put back (see
    /// [`IdentityMatch::Revised`]), and how it stands to `found` if the rest is the same:
    /// `Shortened` with the first duration asked shorter than `found`'s (a run is lengthened,
    /// never cut), else `Revised` with what was revised in words; `None` for a change of the
    /// shortest run-in that is not the one a cut longest run-in makes.
    fn revised_from(&self, found: &ProtocolTimes) -> Option<(StudyIdentity, IdentityMatch)> {
        let (mut adj, mut notes, mut cut) = (self.clone(), Vec::new(), None);
        let (t, a) = (&self.times, &mut adj.times);
        if found.steady_window != t.steady_window {
            notes.push(format!(
                "the steadiness window, {} time units when the study started, is now {}: the complete stages were tested again with it",
                found.steady_window, t.steady_window
            ));
            a.steady_window = found.steady_window;
        }
        // whether `new` lengthens `old` (noted), and the first cut
        let mut lengthened = |old: f64, new: f64, what: &str, option: &'static str| {
            if old > new {
                cut.get_or_insert(Cut {
                    option,
                    asked: new,
                    recorded: old,
                });
            } else if old < new {
                notes.push(format!(
                    "{what} was lengthened from {old} to {new} time units"
                ));
            }
            old < new
        };
        lengthened(found.dynamics, t.dynamics, "the graded run", "--dynamics");
        a.dynamics = found.dynamics;
        let average = "the steady run's averaging";
        lengthened(found.steady_average, t.steady_average, average, "--average");
        a.steady_average = found.steady_average;
        let run_in = "the steady run's longest run-in";
        let longer = lengthened(found.steady_run_in, t.steady_run_in, run_in, "--run-in");
        a.steady_run_in = found.steady_run_in;
        // the shortest run-in follows a longest one cut below it (`final_times`); any other
        // change of it is another study
        if found.steady_run_in_min != t.steady_run_in_min {
            let cut_run_in = found.steady_run_in > t.steady_run_in;
            let follows = (longer && found.steady_run_in_min == found.steady_run_in)
                || (cut_run_in && t.steady_run_in_min == t.steady_run_in);
            if !follows {
                return None;
            }
            if longer {
                notes.push(format!(
                    "the steady run's shortest run-in went from {} to {} time units with it",
                    found.steady_run_in_min, t.steady_run_in_min
                ));
            }
            a.steady_run_in_min = found.steady_run_in_min;
        }
        let m = match cut {
            Some(c) => IdentityMatch::Shortened(c),
            None => IdentityMatch::Revised(notes),
        };
        Some((adj, m))
    }

    /// The debug-text form written before `study.toml` was TOML.
    fn debug_text(&self) -> String {
        self.debug_with(format!("{:?}", self.times))
    }

    /// The debug-text form written before the steadiness guard (its times had no
    /// `steady_run_in_min` and `steady_window`).
    fn debug_text_before_guard(&self) -> String {
        let t = &self.times;
        self.debug_with(format!(
            "ProtocolTimes {{ mix: {:?}, settle_max: {:?}, settle_ke: {:?}, initial: {:?}, steady_run_in: {:?}, steady_average: {:?}, dynamics: {:?} }}",
            t.mix, t.settle_max, t.settle_ke, t.initial, t.steady_run_in, t.steady_average, t.dynamics
        ))
    }

    fn debug_with(&self, times: String) -> String {
        format!(
            "case = \"{}\"\nscale = {}\nbox = {:?}\ntime_scale = {}\nsample_every = {}\nseed = {}\ntimes = \"{}\"\n",
            self.case, self.scale, self.box_side, self.time_scale, self.sample_every, self.seed, times
        )
    }
}

/// How a `study.toml` found on disk stands to the study asked for ([`StudyIdentity::compare`]).
#[derive(Clone, Debug, PartialEq)]
pub enum IdentityMatch {
    /// The same study.
    Same,
    /// The same study, revised: another steadiness window (an older default; the test is
    /// applied again to the complete stages), or a longer graded run, longest run-in or
    /// averaging (the stages that ran to their old end go on from their checkpoints; a steady
    /// run averages the longer time from where it became steady), `super::recheck`. The
    /// revisions in words.
    Revised(Vec<String>),
    /// The same study with a graded run, longest run-in or averaging shorter than it
    /// recorded: refused (a study is lengthened, never cut).
    Shortened(Cut),
    /// Another study.
    Other,
}

/// A duration asked shorter than the study recorded ([`IdentityMatch::Shortened`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cut {
    /// The option that asked it.
    pub option: &'static str,
    /// Asked and recorded [√(d/g)].
    pub asked: f64,
    pub recorded: f64,
}

/// The durations recorded in `text` (a `study.toml`: today's TOML, or the debug text with
/// every duration of session 15's granflow); `None` when neither reads.
pub fn recorded_times(text: &str) -> Option<ProtocolTimes> {
    toml::from_str::<StudyIdentity>(text)
        .ok()
        .map(|i| i.times)
        .or_else(|| debug_times(text))
}

/// The times written in the debug-text form (`times = "ProtocolTimes { mix: 100.0, … }"`),
/// if they have every field of today's.
fn debug_times(text: &str) -> Option<ProtocolTimes> {
    let inner = text.split_once("ProtocolTimes { ")?.1.split_once(" }")?.0;
    let fields: String = inner
        .split(", ")
        .map(|kv| kv.split_once(": ").map(|(k, v)| format!("{k} = {v}\n")))
        .collect::<Option<_>>()?;
    toml::from_str(&fields).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts() -> StudyOptions {
        StudyOptions {
            box_side: Some(6.0),
            scale: 0.4,
            ..StudyOptions::new("ev2", "unused".as_ref())
        }
    }

    #[test]
    fn study_toml_is_toml_that_reads_back_to_the_same_identity() {
        let id = StudyIdentity::of(&opts());
        let text = id.to_toml();
        assert!(!text.contains("Some("), "{text}");
        assert!(!text.contains("ProtocolTimes"), "{text}");
        let v: toml::Table = toml::from_str(&text).unwrap();
        assert_eq!(v["box"].as_float(), Some(6.0));
        assert_eq!(v["case"].as_str(), Some("EV2"));
        assert!(v["times"]["dynamics"].as_float().is_some(), "{text}");
        assert!(id.matches(&text));
        let other = StudyIdentity {
            seed: 2,
            ..id.clone()
        };
        assert!(!other.matches(&text));
        assert_eq!(other.compare(&text), IdentityMatch::Other);
        // another steadiness window, a longer graded run or run-in: the same study, revised
        let mut wider = id.clone();
        wider.times.steady_window *= 2.0;
        wider.times.dynamics += 1.0;
        wider.times.steady_run_in += 1.0;
        wider.times.steady_average += 1.0;
        let IdentityMatch::Revised(notes) = wider.compare(&text) else {
            panic!("revised")
        };
        assert_eq!(notes.len(), 4, "{notes:?}");
        assert!(
            notes.iter().any(|n| n.contains("averaging was lengthened")),
            "{notes:?}"
        );
        // a shorter graded run or longest run-in: the same study cut short, refused by name
        let mut shorter = id.clone();
        shorter.times.dynamics -= 1.0;
        assert!(matches!(
            shorter.compare(&text),
            IdentityMatch::Shortened(c)
                if c.option == "--dynamics" && c.asked == id.times.dynamics - 1.0
                    && c.recorded == id.times.dynamics
        ));
        let mut shorter = id.clone();
        shorter.times.steady_run_in -= 1.0;
        assert!(matches!(
            shorter.compare(&text),
            IdentityMatch::Shortened(c) if c.option == "--run-in"
        ));
        let mut shorter = id.clone();
        shorter.times.steady_average -= 1.0;
        assert!(matches!(
            shorter.compare(&text),
            IdentityMatch::Shortened(c) if c.option == "--average"
        ));
        // and a shorter one beside another change is another study
        shorter.seed = 2;
        assert_eq!(shorter.compare(&text), IdentityMatch::Other);
        // another angle-free duration: another study
        let mut other_mix = wider.clone();
        other_mix.times.mix += 1.0;
        assert_eq!(other_mix.compare(&text), IdentityMatch::Other);
        // no box: the key is left out and reads back as None
        let no_box = StudyIdentity {
            box_side: None,
            ..id
        };
        assert!(!no_box.to_toml().contains("box"));
        assert!(no_box.matches(&no_box.to_toml()));
    }

    /// Directories written in the two debug-text forms are still recognised: the reduced-scale
    /// EV2 of `examples/` (before the steadiness guard) and the full-depth EV2 carried in
    /// `examples/longruns/` (after it; a copy in `testdata/`), each with the options it was run
    /// with.
    #[test]
    fn directories_written_in_the_debug_text_forms_are_recognised() {
        let read = |rel: &str| {
            std::fs::read_to_string(format!("{}/examples/{rel}", env!("CARGO_MANIFEST_DIR")))
                .unwrap()
        };
        let thin = StudyOptions {
            sample_every: 1000,
            steady_run_in: Some(600.0),
            steady_average: Some(400.0),
            dynamics: Some(3000.0),
            ..opts()
        };
        let example = read("study-EV2/study.toml");
        assert!(example.contains("box = Some(6.0)"), "{example}");
        assert!(StudyIdentity::of(&thin).matches(&example));
        let full = StudyOptions {
            box_side: Some(10.0),
            sample_every: 5000,
            dynamics: Some(12000.0),
            // the longest run-in of the time (EV's is 30 000 since session 16)
            steady_run_in: Some(12000.0),
            ..StudyOptions::new("EV2", "unused".as_ref())
        };
        // the EV2 carry's study.toml as session 8's build wrote it (the carry itself is
        // rewritten in the current form once a newer build resumes it)
        let carried = include_str!("testdata/ev2-full-debug-text.toml");
        assert!(carried.contains("steady_window: 250.0"), "{carried}");
        // written with the older window: the same study, to be re-checked with today's
        let IdentityMatch::Revised(notes) = StudyIdentity::of(&full).compare(carried) else {
            panic!("revised")
        };
        assert!(notes.len() == 1 && notes[0].contains("250"), "{notes:?}");
        // and it may be lengthened, not cut
        let longer = StudyOptions {
            dynamics: Some(20000.0),
            ..full.clone()
        };
        assert!(matches!(
            StudyIdentity::of(&longer).compare(carried),
            IdentityMatch::Revised(n) if n.len() == 2
        ));
        let cut = StudyOptions {
            dynamics: Some(10000.0),
            ..full.clone()
        };
        assert_eq!(
            StudyIdentity::of(&cut).compare(carried),
            IdentityMatch::Shortened(Cut {
                option: "--dynamics",
                asked: 10000.0,
                recorded: 12000.0
            })
        );
        assert!(!StudyIdentity::of(&full).matches(carried));
        // another seed is another study, in either form
        let other = StudyOptions { seed: 2, ..full };
        assert!(!StudyIdentity::of(&other).matches(carried));
        let id = StudyIdentity::of(&thin);
        assert!(!id.matches(&id.debug_text().replace("seed = 1", "seed = 2")));
    }
}
