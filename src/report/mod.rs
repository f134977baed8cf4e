//! Results as files, in one place: the CSV / JSON writers ([`files`]), SVG plots ([`plot`]), and
//! each analysis's outcome written as its CSV, JSON and SVG ([`outputs`] and one module per
//! analysis). The analyses below this layer return data and write nothing.

pub mod centroid;
pub mod diffusivity;
pub mod files;
pub mod flow_state;
pub mod outputs;
pub mod plot;
pub mod profiles;
pub mod rotation;
