//! Protobuf schema of granflow recordings (package `granflow.v1`).
//!
//! The types are generated at build time by prost from `proto/granflow/v1/*.proto` (compiled with
//! protox; no system `protoc`). Field documentation, with units, comes from the .proto comments.
//! Units: length d, mass m, time tau = sqrt(d/g), force m g; quaternions are x, y, z, w.
//!
//! Use the types as `crate::stream::proto::Frame`, `crate::stream::proto::RunHeader`, ... (re-exported from
//! [`v1`]).

/// prost-generated types of package `granflow.v1`.
pub mod v1 {
    #![allow(clippy::all, missing_docs, rustdoc::all)]
    include!(concat!(env!("OUT_DIR"), "/granflow.v1.rs"));
}

pub use v1::*;

/// Binary `google.protobuf.FileDescriptorSet` of all `granflow.v1` files (imports included,
/// source info stripped). Embedded in every recording as the schema data of the granflow topics.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/granflow_v1_fds.bin"));

/// Version of the `granflow.v1` schema written into [`RunHeader::schema_version`]: 2 added the
/// typed inclination and slab bins.
pub const SCHEMA_VERSION: u32 = 2;

/// The oldest schema version still read (its header is completed on reading, see
/// `record::reader`).
pub const OLDEST_SCHEMA_VERSION: u32 = 1;

/// Protobuf package of the schema.
pub const PACKAGE: &str = "granflow.v1";
/// Fully qualified protobuf name of [`RunHeader`].
pub const RUN_HEADER_NAME: &str = "granflow.v1.RunHeader";
/// Fully qualified protobuf name of [`Frame`].
pub const FRAME_NAME: &str = "granflow.v1.Frame";
/// Fully qualified protobuf name of [`ContactRecord`].
pub const CONTACT_RECORD_NAME: &str = "granflow.v1.ContactRecord";
/// Fully qualified protobuf name of [`Thermo`].
pub const THERMO_NAME: &str = "granflow.v1.Thermo";

/// A message whose packed arrays do not have consistent lengths.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{message}: {detail}")]
pub struct LayoutError {
    /// Which message ("Frame", "RunHeader", ...).
    pub message: &'static str,
    /// What is inconsistent.
    pub detail: String,
}

fn check_len(
    message: &'static str,
    field: &str,
    len: usize,
    n: usize,
    per: usize,
) -> Result<(), LayoutError> {
    if len != n * per {
        return Err(LayoutError {
            message,
            detail: format!(
                "{field} has {len} values, expected {per} x {n} = {}",
                n * per
            ),
        });
    }
    Ok(())
}

impl Frame {
    /// Number of bodies in the frame.
    pub fn len(&self) -> usize {
        self.id.len()
    }

    /// True if the frame holds no body.
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Position of body `k` (unwrapped), unit d. Panics if `k >= len()`.
    pub fn position_of(&self, k: usize) -> [f64; 3] {
        [
            self.position[3 * k],
            self.position[3 * k + 1],
            self.position[3 * k + 2],
        ]
    }

    /// Orientation of body `k` as a unit quaternion `[x, y, z, w]`. Panics if `k >= len()`.
    pub fn orientation_of(&self, k: usize) -> [f64; 4] {
        let o = &self.orientation[4 * k..4 * k + 4];
        [o[0], o[1], o[2], o[3]]
    }

    /// Checks that every packed array has the length implied by the number of ids
    /// (`contact_stress` may also be empty; `base_force` has 3 values or none).
    pub fn validate(&self) -> Result<(), LayoutError> {
        let n = self.id.len();
        check_len("Frame", "species", self.species.len(), n, 1)?;
        check_len("Frame", "position", self.position.len(), n, 3)?;
        check_len("Frame", "orientation", self.orientation.len(), n, 4)?;
        check_len("Frame", "velocity", self.velocity.len(), n, 3)?;
        check_len(
            "Frame",
            "angular_velocity",
            self.angular_velocity.len(),
            n,
            3,
        )?;
        if !self.contact_stress.is_empty() {
            check_len("Frame", "contact_stress", self.contact_stress.len(), n, 9)?;
        }
        if !self.base_force.is_empty() {
            check_len("Frame", "base_force", self.base_force.len(), 1, 3)?;
        }
        Ok(())
    }
}

impl ContactRecord {
    /// Number of contacts in the record.
    pub fn len(&self) -> usize {
        self.body_i.len()
    }

    /// True if the record holds no contact.
    pub fn is_empty(&self) -> bool {
        self.body_i.is_empty()
    }

    /// Checks that every packed array has the length implied by `body_i`.
    pub fn validate(&self) -> Result<(), LayoutError> {
        let n = self.body_i.len();
        check_len("ContactRecord", "body_j", self.body_j.len(), n, 1)?;
        check_len("ContactRecord", "force", self.force.len(), n, 3)?;
        check_len("ContactRecord", "branch", self.branch.len(), n, 3)?;
        Ok(())
    }
}

impl RunHeader {
    /// The species with id `id`, if any.
    pub fn species_by_id(&self, id: u32) -> Option<&Species> {
        self.species.iter().find(|s| s.id == id)
    }

    /// Number of frozen base bodies.
    pub fn base_count(&self) -> usize {
        self.base.as_ref().map_or(0, |b| b.id.len())
    }

    /// Checks array lengths (gravity, species inertia and component offsets, base arrays) and
    /// that `dt` is positive and finite.
    pub fn validate(&self) -> Result<(), LayoutError> {
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(LayoutError {
                message: "RunHeader",
                detail: format!("dt = {} is not a positive finite time step", self.dt),
            });
        }
        if !self.gravity.is_empty() {
            check_len("RunHeader", "gravity", self.gravity.len(), 1, 3)?;
        }
        for s in &self.species {
            if !s.inertia.is_empty() {
                check_len("RunHeader", "species.inertia", s.inertia.len(), 1, 3)?;
            }
            for c in &s.components {
                check_len(
                    "RunHeader",
                    "species.components.offset",
                    c.offset.len(),
                    1,
                    3,
                )?;
            }
        }
        if let Some(b) = &self.base {
            let n = b.id.len();
            check_len("RunHeader", "base.species", b.species.len(), n, 1)?;
            check_len("RunHeader", "base.position", b.position.len(), n, 3)?;
            check_len("RunHeader", "base.orientation", b.orientation.len(), n, 4)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message as _;

    #[test]
    fn descriptor_set_contains_all_files_without_source_info() {
        let fds = prost_types::FileDescriptorSet::decode(FILE_DESCRIPTOR_SET).unwrap();
        let mut names: Vec<_> = fds.file.iter().map(|f| f.name().to_string()).collect();
        names.sort();
        assert_eq!(
            names,
            [
                "granflow/v1/contacts.proto",
                "granflow/v1/frame.proto",
                "granflow/v1/header.proto",
                "granflow/v1/thermo.proto"
            ]
        );
        assert!(fds.file.iter().all(|f| f.source_code_info.is_none()));
        let messages: Vec<String> = fds
            .file
            .iter()
            .flat_map(|f| {
                f.message_type
                    .iter()
                    .map(move |m| format!("{}.{}", f.package(), m.name()))
            })
            .collect();
        for name in [
            RUN_HEADER_NAME,
            FRAME_NAME,
            CONTACT_RECORD_NAME,
            THERMO_NAME,
        ] {
            assert!(messages.iter().any(|m| m == name), "{name} missing");
        }
    }

    #[test]
    fn frame_validation() {
        let mut f = Frame {
            id: vec![1, 2],
            species: vec![0, 0],
            position: vec![0.0; 6],
            orientation: vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            velocity: vec![0.0; 6],
            angular_velocity: vec![0.0; 6],
            ..Default::default()
        };
        assert!(f.validate().is_ok());
        f.contact_stress = vec![0.0; 17];
        let e = f.validate().unwrap_err();
        assert!(e.to_string().contains("contact_stress"), "{e}");
    }
}
