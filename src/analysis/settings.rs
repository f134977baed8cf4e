//! The `[analysis]` settings, re-exported from [`crate::config::analysis`] (so that the
//! configuration depends on no consumer); the consumers they switch on are made by
//! `crate::report::outputs::build_consumers`.

pub use crate::config::analysis::*;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_roundtrip_and_validate() {
        let c = AnalysisConfig::default();
        c.validate().unwrap();
        assert_eq!(c.slabs.bin_dy, 1.0);
        assert_eq!(c.averaging.n_sets, 4);
        assert_eq!(c.slabs.d_mix, DMixChoice::Geometric);
        assert_eq!(c.slabs.volume_fraction, PhiMode::Centre);
        assert!(c.consumers.profiles && c.consumers.rotation);
        let text = toml::to_string(&c).unwrap();
        assert_eq!(AnalysisConfig::from_toml(&text).unwrap(), c);
        let parsed = AnalysisConfig::from_toml(
            "label = \"x\"\n[slabs]\nvolume_fraction = \"exact\"\nd_mix = \"volume\"\n\
             [msd]\nlag_window = [1.0, 4.0]\n[centroid]\ndelta = 20.0\n",
        )
        .unwrap();
        assert_eq!(parsed.slabs.volume_fraction, PhiMode::Exact);
        assert_eq!(parsed.slabs.d_mix, DMixChoice::Volume);
        assert_eq!(parsed.msd.lag_window, (1.0, 4.0));
        assert_eq!(parsed.centroid.delta, Some(20.0));
        assert_eq!(parsed.averaging.dense_hi, 0.8);
    }

    #[test]
    fn errors_name_the_field() {
        let e = AnalysisConfig::from_toml("[slabs]\nbin_dy = -1.0\n").unwrap_err();
        assert!(e.to_string().contains("slabs.bin_dy"), "{e}");
        assert!(e.to_string().contains("[0.01, 100]"), "{e}");
        let e = AnalysisConfig::from_toml("[averaging]\ndense_lo = 0.9\n").unwrap_err();
        assert!(e.to_string().contains("averaging.dense_hi"), "{e}");
        let e = AnalysisConfig::from_toml("[msd]\nlag_window = [1.0, 50.0]\n").unwrap_err();
        assert!(e.to_string().contains("msd.lag_window[1]"), "{e}");
        let e = AnalysisConfig::from_toml("[averaging]\nn_sets = 0\n").unwrap_err();
        assert!(e.to_string().contains("averaging.n_sets"), "{e}");
        let e = AnalysisConfig::from_toml("[slabs]\nbinn_dy = 1.0\n").unwrap_err();
        assert!(e.to_string().contains("binn_dy"), "{e}");
        let e = AnalysisConfig::from_toml("[slabs]\nd_mix = \"mean\"\n").unwrap_err();
        assert!(matches!(e, AnalysisConfigError::Parse(_)), "{e}");
    }
}
