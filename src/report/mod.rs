//! Drawing results: the SVG plotting helpers.

pub mod plot;
