//! The checks of a [`Config`] that need the layers above the schema: each species' body
//! template, the box against the largest body, the time step against the shortest contact, and
//! the starting lattice against the escape height. [`Config::validate`] is the schema's own
//! ranges ([`Config::check_ranges`], in `config`, a leaf) followed by these, so that the schema
//! depends on nothing and validation may use the bodies, the contact law and the chute.

use crate::config::{range_err, Config, ConfigError, InitMode, MAX_SIDE};

impl Config {
    /// Check every field's range, and that a data file it needs exists. The message names the
    /// field and the allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_with(true)
    }

    /// [`Config::validate`] without the data-file check: for a resumed run, which reads its
    /// state from the checkpoint, not from the data file (which may have moved since).
    pub fn validate_resumed(&self) -> Result<(), ConfigError> {
        self.validate_with(false)
    }

    fn validate_with(&self, files: bool) -> Result<(), ConfigError> {
        self.check_ranges(files)?;
        self.check_bodies_and_box()?;
        self.check_time_step_and_lattice()
    }

    /// Every species' template is one connected body, and the box holds the largest body with
    /// unique periodic images: L ≥ 3 × (largest pair cutoff).
    fn check_bodies_and_box(&self) -> Result<(), ConfigError> {
        let ch = &self.chute;
        let mut max_extent: f64 = ch.base_diameter * ch.base_lambda;
        for (k, s) in self.species.iter().enumerate() {
            let template = crate::geometry::body::template_of(s);
            template
                .validate()
                .map_err(|e| ConfigError::Invalid(format!("species[{k}] (`{}`): {e}", s.name)))?;
            max_extent = max_extent.max(2.0 * template.max_extent());
        }
        let cutoff = max_extent + self.neighbor.skin;
        let min_l = 3.0 * cutoff;
        for (name, l) in [("chute.lx", ch.lx), ("chute.lz", ch.lz)] {
            if !(l.is_finite() && l >= min_l && l <= MAX_SIDE) {
                return Err(range_err(
                    name,
                    l,
                    &format!(
                        "[{min_l:.3}, {MAX_SIDE}] d (at least 3 x the largest body size + skin)"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The time step against the shortest binary contact, and the lattice against the box.
    fn check_time_step_and_lattice(&self) -> Result<(), ConfigError> {
        let (r, ch, i) = (&self.run, &self.chute, &self.init);
        let species = crate::setup::chute::species_of(self, self.chute.base_diameter)
            .map_err(|e| ConfigError::Invalid(e.to_string()))?;
        // the very parameters the solver builds (engine::params), the refusal reported here as
        // the field's range
        if let Err(e) = crate::engine::params::StepParams::new(self, &species) {
            return Err(range_err(
                "run.dt",
                r.dt,
                &format!(
                    "(0, {:.3e}] (t_c/10, with the shortest contact time t_c = {:.3e})",
                    e.max, e.tc
                ),
            ));
        }
        if i.mode == InitMode::Lattice {
            let lat = crate::setup::chute::lattice(
                self,
                &species,
                crate::setup::chute::base_top_bound(self),
            )
            .map_err(|e| ConfigError::Invalid(e.to_string()))?;
            let total: usize = self.species.iter().map(|s| s.count).sum();
            let layers = total.div_ceil(lat.nx * lat.nz).max(1);
            let top = lat.y0 + (layers - 1) as f64 * lat.a;
            if ch.escape_height <= top + lat.a {
                return Err(range_err(
                    "chute.escape_height",
                    ch.escape_height,
                    &format!(
                        "above {:.2} (the starting lattice reaches y = {top:.2})",
                        top + lat.a
                    ),
                ));
            }
        }
        Ok(())
    }
}
