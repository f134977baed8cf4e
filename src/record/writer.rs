//! The recorder: a [`Consumer`] writing the stream to an MCAP file.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Attachment, Compression, WriteOptions, Writer};

use super::viz::SceneBuilder;
use super::{
    sim_time_ns, CONFIG_ATTACHMENT, CONFIG_MEDIA_TYPE, ENCODING, METADATA_NAME, SCENE_UPDATE_NAME,
    TOPIC_CONTACTS, TOPIC_FRAME, TOPIC_HEADER, TOPIC_THERMO, TOPIC_VIZ,
};
use crate::stream::proto;
use crate::stream::{Consumer, ConsumerError, Message};

/// Target uncompressed chunk size. Unit: bytes.
pub const CHUNK_SIZE: u64 = 1 << 20;

/// Options of the [`Recorder`].
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderOptions {
    /// Output file (created or truncated).
    pub path: PathBuf,
    /// Close the current chunk and flush it to the OS every `flush_every` frames, so that a
    /// killed run is readable up to the last flush; 0 flushes only at the start and at finish
    /// (chunks that fill up, 1 MiB, are written anyway).
    pub flush_every: u64,
    /// Write a `foxglove.SceneUpdate` on `/viz/particles` for frame 0 of the stream and then
    /// every `viz_every`-th frame; 0 writes no scene (and no viz channel).
    pub viz_every: u64,
    /// Record [`Message::Contacts`] on `/granflow/contacts`; if false they are ignored.
    pub contacts: bool,
    /// zstd compression level of the chunks (1 to 19; 0 means the library default, 3).
    pub zstd_level: u32,
}

impl RecorderOptions {
    /// Defaults: flush every 20 frames, a scene every 10 frames, no contacts, zstd level 3.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        RecorderOptions {
            path: path.into(),
            flush_every: 20,
            viz_every: 10,
            contacts: false,
            zstd_level: 3,
        }
    }
}

/// A rough size of a recording, in bytes, from its expected content:
/// - `n_bodies` mobile bodies per frame, `n_frames` frames;
/// - `viz_frames` scene updates, each with `n_bodies * spheres_per_body + n_base_spheres`
///   spheres;
/// - `contact_records` contact records of `contacts_per_record` contacts each.
///
/// Assumes zstd shrinks simulation doubles to ~75 % and scenes to ~50 %, so expect ±30 %.
pub fn estimate_size_bytes(
    n_bodies: u64,
    n_frames: u64,
    viz_frames: u64,
    spheres_per_body: f64,
    n_base_spheres: u64,
    contact_records: u64,
    contacts_per_record: u64,
) -> u64 {
    // Per body: id and species varints (~3 bytes), position 24, orientation 32, velocity 24,
    // angular velocity 24, contact stress 72.
    const FRAME_BYTES_PER_BODY: f64 = 179.0;
    // One sphere: pose (position 29 + orientation 11 + 2), size 29, colour 38, tag 2.
    const SPHERE_BYTES: f64 = 111.0;
    // Two id varints (~5 bytes) plus force and branch, 48.
    const CONTACT_BYTES: f64 = 53.0;
    // Message record (31) + message index entry (16).
    const PER_MESSAGE: f64 = 47.0;
    let fixed = 2.0 * (3.0 * proto::FILE_DESCRIPTOR_SET.len() as f64 + 5_500.0) + 4_000.0;
    // zstd ratios measured on real recordings: 0.38 for the default run (frames every 0.01 time
    // units, much alike), 0.59 for a full-depth SS4 run (every 0.5); 0.5 and 0.45 sit between.
    const FRAME_RATIO: f64 = 0.5;
    const VIZ_RATIO: f64 = 0.45;
    let frames = n_frames as f64
        * (n_bodies as f64 * FRAME_BYTES_PER_BODY * FRAME_RATIO + 60.0 + PER_MESSAGE);
    let spheres = n_bodies as f64 * spheres_per_body + n_base_spheres as f64;
    let viz = viz_frames as f64 * (spheres * SPHERE_BYTES * VIZ_RATIO + 200.0 + PER_MESSAGE);
    let contacts = contact_records as f64
        * (contacts_per_record as f64 * CONTACT_BYTES * 0.8 + 30.0 + PER_MESSAGE);
    let payload = frames + viz + contacts;
    // Chunk headers and chunk indexes (~150 bytes per chunk of 1 MiB).
    let chunks = (payload / CHUNK_SIZE as f64).ceil() * 150.0;
    (fixed + payload + chunks).round() as u64
}

struct Open {
    writer: Writer<BufWriter<File>>,
    dt: f64,
    frame_channel: u16,
    contacts_channel: Option<u16>,
    viz_channel: Option<u16>,
    thermo_channel: u16,
    scene: Option<SceneBuilder>,
    frame_seq: u32,
    contacts_seq: u32,
    viz_seq: u32,
    thermo_seq: u32,
    frames: u64,
    contacts: u64,
    scenes: u64,
    last_frame_step: Option<u64>,
    last_contacts_step: Option<u64>,
    buf: Vec<u8>,
}

/// Writes the stream to an MCAP file (see [the module docs](crate::record)).
///
/// [`Consumer::finish`] writes the summary and footer and closes the file; without it the file
/// is readable only up to the last flush (the reader recovers it with a warning).
pub struct Recorder {
    opts: RecorderOptions,
    open: Option<Open>,
    finished: bool,
}

impl Recorder {
    /// A recorder with these options (nothing is written before [`Consumer::start`]).
    pub fn new(opts: RecorderOptions) -> Recorder {
        Recorder {
            opts,
            open: None,
            finished: false,
        }
    }

    /// The output path.
    pub fn path(&self) -> &Path {
        &self.opts.path
    }
}

fn run_config(header: &proto::RunHeader, opts: &RecorderOptions) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    let bx = header.r#box.unwrap_or_default();
    let join = |v: &[f64]| {
        v.iter()
            .map(|x| x.to_string())
            .collect::<Vec<_>>()
            .join(",")
    };
    let mut put = |k: &str, v: String| {
        m.insert(k.to_string(), v);
    };
    put("granflow_version", header.granflow_version.clone());
    put("schema_version", header.schema_version.to_string());
    put("dt", header.dt.to_string());
    put("sample_every", header.sample_every.to_string());
    put("damping", header.damping.clone());
    put("lx", bx.lx.to_string());
    put("ly", bx.ly.to_string());
    put("lz", bx.lz.to_string());
    put("periodic_x", bx.periodic_x.to_string());
    put("periodic_z", bx.periodic_z.to_string());
    put("gravity", join(&header.gravity));
    put("mobile_count", header.mobile_count.to_string());
    put("base_count", header.base_count().to_string());
    put(
        "species",
        header
            .species
            .iter()
            .map(|s| format!("{}:{}", s.id, s.name))
            .collect::<Vec<_>>()
            .join(","),
    );
    put("recorder.flush_every", opts.flush_every.to_string());
    put("recorder.viz_every", opts.viz_every.to_string());
    put("recorder.contacts", opts.contacts.to_string());
    put("recorder.zstd_level", opts.zstd_level.to_string());
    m
}

/// Creates (or truncates) the output file and an MCAP writer on it: zstd chunks of
/// [`CHUNK_SIZE`] bytes at `opts.zstd_level`, one compression thread, library "granflow <version>".
fn mcap_writer(
    opts: &RecorderOptions,
    header: &proto::RunHeader,
) -> Result<Writer<BufWriter<File>>, ConsumerError> {
    let file = File::create(&opts.path)?;
    let library = format!("granflow {}", header.granflow_version);
    Ok(WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .compression_level(opts.zstd_level)
        .compression_threads(1)
        .chunk_size(Some(CHUNK_SIZE))
        .library(library)
        .create(BufWriter::with_capacity(1 << 20, file))?)
}

/// Writes the `run_config` metadata and the `config.toml` attachment. Metadata and attachments
/// close the current chunk: they are written before any schema, channel or message, so the
/// first chunk holds the channels and the header.
fn write_run_description(
    writer: &mut Writer<BufWriter<File>>,
    opts: &RecorderOptions,
    header: &proto::RunHeader,
) -> Result<(), ConsumerError> {
    writer.write_metadata(&Metadata {
        name: METADATA_NAME.to_string(),
        metadata: run_config(header, opts),
    })?;
    writer.attach(&Attachment {
        log_time: 0,
        create_time: 0,
        name: CONFIG_ATTACHMENT.to_string(),
        media_type: CONFIG_MEDIA_TYPE.to_string(),
        data: std::borrow::Cow::Borrowed(header.config_toml.as_bytes()),
    })?;
    Ok(())
}

/// The channel ids of a recording.
struct Channels {
    /// The run header ([`TOPIC_HEADER`]).
    header: u16,
    /// The frames ([`TOPIC_FRAME`]).
    frame: u16,
    /// The contact records ([`TOPIC_CONTACTS`]), if recorded.
    contacts: Option<u16>,
    /// The Foxglove scenes ([`TOPIC_VIZ`]), if drawn.
    viz: Option<u16>,
    /// The thermo samples ([`TOPIC_THERMO`]).
    thermo: u16,
}

impl Channels {
    /// Adds the schemas and channels, in this order: header, frame, then contacts (if
    /// `contacts`), the scene (if `viz`) and thermo.
    fn add(
        writer: &mut Writer<BufWriter<File>>,
        contacts: bool,
        viz: bool,
    ) -> Result<Channels, ConsumerError> {
        let fds = proto::FILE_DESCRIPTOR_SET;
        let none = BTreeMap::new();
        let header_schema = writer.add_schema(proto::RUN_HEADER_NAME, ENCODING, fds)?;
        let header = writer.add_channel(header_schema, TOPIC_HEADER, ENCODING, &none)?;
        let frame_schema = writer.add_schema(proto::FRAME_NAME, ENCODING, fds)?;
        let frame = writer.add_channel(frame_schema, TOPIC_FRAME, ENCODING, &none)?;
        let contacts = if contacts {
            let s = writer.add_schema(proto::CONTACT_RECORD_NAME, ENCODING, fds)?;
            Some(writer.add_channel(s, TOPIC_CONTACTS, ENCODING, &none)?)
        } else {
            None
        };
        let viz = if viz {
            let schema = <foxglove::messages::SceneUpdate as foxglove::Encode>::get_schema()
                .ok_or_else(|| ConsumerError::Other("foxglove SceneUpdate has no schema".into()))?;
            debug_assert_eq!(schema.name, SCENE_UPDATE_NAME);
            let s = writer.add_schema(&schema.name, &schema.encoding, &schema.data)?;
            Some(writer.add_channel(s, TOPIC_VIZ, ENCODING, &none)?)
        } else {
            None
        };
        let thermo_schema = writer.add_schema(proto::THERMO_NAME, ENCODING, fds)?;
        let thermo = writer.add_channel(thermo_schema, TOPIC_THERMO, ENCODING, &none)?;
        Ok(Channels {
            header,
            frame,
            contacts,
            viz,
            thermo,
        })
    }
}

impl Open {
    fn create(opts: &RecorderOptions, header: &proto::RunHeader) -> Result<Open, ConsumerError> {
        header.validate()?;
        if header.schema_version != proto::SCHEMA_VERSION {
            return Err(ConsumerError::Invalid(format!(
                "header has schema_version {}, this recorder writes {}",
                header.schema_version,
                proto::SCHEMA_VERSION
            )));
        }
        let scene = if opts.viz_every > 0 {
            Some(SceneBuilder::new(header)?)
        } else {
            None
        };
        let mut writer = mcap_writer(opts, header)?;
        write_run_description(&mut writer, opts, header)?;
        let channels = Channels::add(&mut writer, opts.contacts, scene.is_some())?;
        let mut buf = Vec::new();
        prost::Message::encode(header, &mut buf)?;
        writer.write_to_known_channel(
            &MessageHeader {
                channel_id: channels.header,
                sequence: 0,
                log_time: 0,
                publish_time: 0,
            },
            &buf,
        )?;
        writer.flush()?;
        Ok(Open {
            writer,
            dt: header.dt,
            frame_channel: channels.frame,
            contacts_channel: channels.contacts,
            viz_channel: channels.viz,
            thermo_channel: channels.thermo,
            scene,
            frame_seq: 0,
            contacts_seq: 0,
            viz_seq: 0,
            thermo_seq: 0,
            frames: 0,
            contacts: 0,
            scenes: 0,
            last_frame_step: None,
            last_contacts_step: None,
            buf,
        })
    }

    fn log_time(&self, step: u64) -> Result<u64, ConsumerError> {
        sim_time_ns(step, self.dt).ok_or_else(|| {
            ConsumerError::Invalid(format!(
                "step {step} x dt {} overflows the ns clock",
                self.dt
            ))
        })
    }

    fn write(
        &mut self,
        channel_id: u16,
        sequence: u32,
        log_time: u64,
        msg: &impl prost::Message,
    ) -> Result<(), ConsumerError> {
        self.buf.clear();
        msg.encode(&mut self.buf)?;
        self.writer.write_to_known_channel(
            &MessageHeader {
                channel_id,
                sequence,
                log_time,
                publish_time: log_time,
            },
            &self.buf,
        )?;
        Ok(())
    }

    fn frame(&mut self, frame: &proto::Frame, opts: &RecorderOptions) -> Result<(), ConsumerError> {
        frame.validate()?;
        if let Some(last) = self.last_frame_step {
            if frame.step <= last {
                return Err(ConsumerError::Invalid(format!(
                    "frame step {} does not follow step {last}",
                    frame.step
                )));
            }
        }
        let t = self.log_time(frame.step)?;
        let index = self.frames;
        self.write(self.frame_channel, self.frame_seq, t, frame)?;
        self.frame_seq = self.frame_seq.wrapping_add(1);
        self.frames += 1;
        self.last_frame_step = Some(frame.step);
        if let (Some(scene), Some(ch)) = (&self.scene, self.viz_channel) {
            if index.is_multiple_of(opts.viz_every) {
                let update = scene.scene(frame, t)?;
                self.write(ch, self.viz_seq, t, &update)?;
                self.viz_seq = self.viz_seq.wrapping_add(1);
                self.scenes += 1;
            }
        }
        if opts.flush_every > 0 && self.frames.is_multiple_of(opts.flush_every) {
            self.writer.flush()?;
        }
        Ok(())
    }

    fn contact_record(&mut self, rec: &proto::ContactRecord) -> Result<(), ConsumerError> {
        let Some(ch) = self.contacts_channel else {
            return Ok(());
        };
        rec.validate()?;
        if let Some(last) = self.last_contacts_step {
            if rec.step <= last {
                return Err(ConsumerError::Invalid(format!(
                    "contact record step {} does not follow step {last}",
                    rec.step
                )));
            }
        }
        let t = self.log_time(rec.step)?;
        self.write(ch, self.contacts_seq, t, rec)?;
        self.contacts_seq = self.contacts_seq.wrapping_add(1);
        self.contacts += 1;
        self.last_contacts_step = Some(rec.step);
        Ok(())
    }

    /// Writes one thermo sample at its step's log time.
    fn thermo(&mut self, th: &proto::Thermo) -> Result<(), ConsumerError> {
        let t = self.log_time(th.step)?;
        self.write(self.thermo_channel, self.thermo_seq, t, th)?;
        self.thermo_seq = self.thermo_seq.wrapping_add(1);
        Ok(())
    }
}

impl Consumer for Recorder {
    fn name(&self) -> &str {
        "recorder"
    }

    fn start(&mut self, header: &proto::RunHeader) -> Result<(), ConsumerError> {
        if self.open.is_some() || self.finished {
            return Err(ConsumerError::Invalid("recorder started twice".into()));
        }
        self.open = Some(Open::create(&self.opts, header)?);
        Ok(())
    }

    fn message(&mut self, msg: &Message) -> Result<(), ConsumerError> {
        let open = self
            .open
            .as_mut()
            .ok_or_else(|| ConsumerError::Invalid("recorder got a message before start".into()))?;
        match msg {
            Message::Frame(f) => open.frame(f, &self.opts),
            Message::Contacts(c) => open.contact_record(c),
            Message::Thermo(t) => open.thermo(t),
        }
    }

    fn finish(&mut self) -> Result<String, ConsumerError> {
        self.finished = true;
        let Some(mut open) = self.open.take() else {
            return Ok(format!("nothing recorded to {}", self.opts.path.display()));
        };
        let summary = open.writer.finish()?;
        let file = open
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| ConsumerError::Io(e.into_error()))?;
        file.sync_all()?;
        let bytes = file.metadata()?.len();
        Ok(format!(
            "{} frames, {} scenes, {} contact records -> {} ({:.1} MB, {} chunks)",
            open.frames,
            open.scenes,
            open.contacts,
            self.opts.path.display(),
            bytes as f64 / 1e6,
            summary.chunk_indexes.len()
        ))
    }
}
