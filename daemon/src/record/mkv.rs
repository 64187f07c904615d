//! Matroska as camd writes it: one video track of whole frames, written so that a file cut off
//! at any byte still plays up to its last complete block.
//!
//! Layout of a file (EBML element names as in RFC 9559):
//!
//! ```text
//! EBML header (DocType matroska)
//! Segment, size unknown while writing (8-byte size field, filled in at close)
//!   SeekHead   Info, Tracks, Tags — and a Void the size of a Seek entry for the Cues
//!   Info       TimestampScale 100 µs, DateUTC (the recording's epoch), a Void for Duration
//!   Tracks     one TrackEntry: V_MJPEG (or V_ELPHEL_JP4), the frame size
//!   Tags       port, first frame, epoch, Bayer pattern (JP4)
//!   Cluster    size unknown while open (8-byte size field), Timestamp, SimpleBlocks
//!   ...        a new cluster at least every second
//!   Cues       one CuePoint per cluster (written at close)
//! ```
//!
//! Every block goes to the file with one `write` as it comes (no user-space buffer), so what a
//! killed process had written is in the file. Closing fills in the sizes and the two reserved
//! Voids in place (no byte moves) and appends the Cues; [`super::check`] does the same for a
//! file whose writer died, from what it finds in the file.

use std::fs::File;
use std::io::{self, IoSlice, Write};
use std::os::unix::fs::FileExt;

/// Element ids (RFC 9559).
pub mod id {
    pub const EBML: u32 = 0x1A45_DFA3;
    pub const EBML_VERSION: u32 = 0x4286;
    pub const EBML_READ_VERSION: u32 = 0x42F7;
    pub const EBML_MAX_ID_LENGTH: u32 = 0x42F2;
    pub const EBML_MAX_SIZE_LENGTH: u32 = 0x42F3;
    pub const DOC_TYPE: u32 = 0x4282;
    pub const DOC_TYPE_VERSION: u32 = 0x4287;
    pub const DOC_TYPE_READ_VERSION: u32 = 0x4285;
    pub const SEGMENT: u32 = 0x1853_8067;
    pub const SEEK_HEAD: u32 = 0x114D_9B74;
    pub const SEEK: u32 = 0x4DBB;
    pub const SEEK_ID: u32 = 0x53AB;
    pub const SEEK_POSITION: u32 = 0x53AC;
    pub const INFO: u32 = 0x1549_A966;
    pub const TIMESTAMP_SCALE: u32 = 0x2A_D7B1;
    pub const DURATION: u32 = 0x4489;
    pub const DATE_UTC: u32 = 0x4461;
    pub const MUXING_APP: u32 = 0x4D80;
    pub const WRITING_APP: u32 = 0x5741;
    pub const TITLE: u32 = 0x7BA9;
    pub const TRACKS: u32 = 0x1654_AE6B;
    pub const TRACK_ENTRY: u32 = 0xAE;
    pub const TRACK_NUMBER: u32 = 0xD7;
    pub const TRACK_UID: u32 = 0x73C5;
    pub const TRACK_TYPE: u32 = 0x83;
    pub const FLAG_LACING: u32 = 0x9C;
    pub const DEFAULT_DURATION: u32 = 0x23_E383;
    pub const NAME: u32 = 0x536E;
    pub const CODEC_ID: u32 = 0x86;
    pub const VIDEO: u32 = 0xE0;
    pub const PIXEL_WIDTH: u32 = 0xB0;
    pub const PIXEL_HEIGHT: u32 = 0xBA;
    pub const TAGS: u32 = 0x1254_C367;
    pub const TAG: u32 = 0x7373;
    pub const TARGETS: u32 = 0x63C0;
    pub const SIMPLE_TAG: u32 = 0x67C8;
    pub const TAG_NAME: u32 = 0x45A3;
    pub const TAG_STRING: u32 = 0x4487;
    pub const CLUSTER: u32 = 0x1F43_B675;
    pub const TIMESTAMP: u32 = 0xE7;
    pub const SIMPLE_BLOCK: u32 = 0xA3;
    pub const CUES: u32 = 0x1C53_BB6B;
    pub const CUE_POINT: u32 = 0xBB;
    pub const CUE_TIME: u32 = 0xB3;
    pub const CUE_TRACK_POSITIONS: u32 = 0xB7;
    pub const CUE_TRACK: u32 = 0xF7;
    pub const CUE_CLUSTER_POSITION: u32 = 0xF1;
    pub const VOID: u32 = 0xEC;
}

/// Nanoseconds per timestamp unit: 100 µs, so that a block's 16-bit offset from its cluster
/// reaches ±3.2 s (clusters are at most [`CLUSTER_UNITS`] long) and frame times keep a
/// resolution far below any frame period.
pub const TIMESTAMP_SCALE_NS: u64 = 100_000;
pub const UNIT_US: u64 = TIMESTAMP_SCALE_NS / 1000;
/// A cluster spans at most one second.
pub const CLUSTER_UNITS: u64 = 1_000_000_000 / TIMESTAMP_SCALE_NS;
/// The 8-byte size field of an element whose size is not known yet.
pub const UNKNOWN_SIZE: [u8; 8] = [0x01, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF];
/// The one track's number.
pub const TRACK: u64 = 1;
/// Bytes of a SimpleBlock's header before the frame: id, 8-byte size, track, time, flags.
pub const BLOCK_HEADER_MAX: usize = 1 + 8 + 4;
/// Seconds from 1970-01-01 to Matroska's DateUTC origin, 2001-01-01T00:00:00Z.
const DATE_UTC_ORIGIN_S: u64 = 978_307_200;

/// What a track carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Codec {
    /// Colour or monochrome JPEG files, each with its Exif.
    Mjpeg,
    /// Elphel JP4: a monochrome JPEG whose 16×16 macroblocks hold the four Bayer colours in
    /// four 8×8 blocks (`camd record export` turns it back into a Bayer image).
    Jp4,
}

impl Codec {
    pub fn codec_id(self) -> &'static str {
        match self {
            Codec::Mjpeg => "V_MJPEG",
            Codec::Jp4 => "V_ELPHEL_JP4",
        }
    }

    pub fn from_codec_id(text: &str) -> Option<Codec> {
        [Codec::Mjpeg, Codec::Jp4]
            .into_iter()
            .find(|c| c.codec_id() == text)
    }
}

/// The fixed part of a file: what its header says.
#[derive(Debug, Clone)]
pub struct TrackSpec {
    pub codec: Codec,
    pub width: u32,
    pub height: u32,
    /// Track name and title, e.g. "camd port 0".
    pub name: String,
    /// Nominal frame period (DefaultDuration), if known.
    pub frame_period_ns: Option<u64>,
    /// The recording's time origin (camera clock, µs since 1970): block times count from it.
    pub epoch_us: u64,
    /// Segment-wide tags (name, value).
    pub tags: Vec<(String, String)>,
}

// ---- EBML encoding ------------------------------------------------------------------------

pub fn put_id(out: &mut Vec<u8>, id: u32) {
    let bytes = id.to_be_bytes();
    let skip = bytes.iter().position(|&b| b != 0).unwrap_or(3);
    out.extend_from_slice(&bytes[skip..]);
}

/// A size as the shortest EBML variable-length integer (all-ones is reserved for "unknown").
pub fn put_size(out: &mut Vec<u8>, size: u64) {
    let len = (1..=8usize)
        .find(|&l| size < (1u64 << (7 * l)) - 1)
        .unwrap_or(8);
    let marked = size | (1u64 << (7 * len));
    out.extend_from_slice(&marked.to_be_bytes()[8 - len..]);
}

/// A size in the 8-byte form (for fields reserved before the size is known).
pub fn size8(size: u64) -> [u8; 8] {
    (size | (1u64 << 56)).to_be_bytes()
}

fn element(out: &mut Vec<u8>, id: u32, body: &[u8]) {
    put_id(out, id);
    put_size(out, body.len() as u64);
    out.extend_from_slice(body);
}

fn uint(out: &mut Vec<u8>, id: u32, value: u64) {
    let bytes = value.to_be_bytes();
    let skip = bytes.iter().position(|&b| b != 0).unwrap_or(7);
    element(out, id, &bytes[skip..]);
}

fn uint8(out: &mut Vec<u8>, id: u32, value: u64) {
    element(out, id, &value.to_be_bytes());
}

fn float(out: &mut Vec<u8>, id: u32, value: f64) {
    element(out, id, &value.to_be_bytes());
}

fn string(out: &mut Vec<u8>, id: u32, text: &str) {
    element(out, id, text.as_bytes());
}

fn master(out: &mut Vec<u8>, id: u32, fill: impl FnOnce(&mut Vec<u8>)) {
    let mut body = Vec::new();
    fill(&mut body);
    element(out, id, &body);
}

/// A Void element of exactly `total` bytes (≥ 2, < 129).
fn void(out: &mut Vec<u8>, total: usize) {
    debug_assert!((2..129).contains(&total));
    out.push(id::VOID as u8);
    out.push(0x80 | (total - 2) as u8);
    out.resize(out.len() + total - 2, 0);
}

/// A SeekHead entry for the element `target` at `position` (fixed size, whatever the
/// position: [`CUES_SEEK_BYTES`]).
fn seek_entry(out: &mut Vec<u8>, target: u32, position: u64) {
    master(out, id::SEEK, |s| {
        element(s, id::SEEK_ID, &target.to_be_bytes());
        uint8(s, id::SEEK_POSITION, position);
    });
}

/// The Seek entry for the Cues at `position`.
fn cues_seek(position: u64) -> Vec<u8> {
    let mut out = Vec::with_capacity(CUES_SEEK_BYTES);
    seek_entry(&mut out, id::CUES, position);
    out
}

/// Bytes of the Seek entry for the Cues, and of the Void reserved for it.
pub const CUES_SEEK_BYTES: usize = 2 + 1 + (2 + 1 + 4) + (2 + 1 + 8);
/// Bytes of the Duration element, and of the Void reserved for it.
pub const DURATION_BYTES: usize = 2 + 1 + 8;

/// Where a file's patchable fields are (byte offsets in the file).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// The Segment's 8-byte size field.
    pub segment_size_at: u64,
    /// The Segment's first data byte (positions in SeekHead and Cues count from here).
    pub segment_start: u64,
    /// The Void reserved for the Cues' Seek entry.
    pub cues_seek_at: u64,
    /// The Void reserved for Duration.
    pub duration_at: u64,
}

/// The head of a file up to its first cluster, and where its patchable fields are.
pub fn file_head(spec: &TrackSpec) -> (Vec<u8>, Layout) {
    let mut out = Vec::with_capacity(512);
    master(&mut out, id::EBML, |e| {
        uint(e, id::EBML_VERSION, 1);
        uint(e, id::EBML_READ_VERSION, 1);
        uint(e, id::EBML_MAX_ID_LENGTH, 4);
        uint(e, id::EBML_MAX_SIZE_LENGTH, 8);
        string(e, id::DOC_TYPE, "matroska");
        uint(e, id::DOC_TYPE_VERSION, 4);
        uint(e, id::DOC_TYPE_READ_VERSION, 2);
    });
    put_id(&mut out, id::SEGMENT);
    let segment_size_at = out.len() as u64;
    out.extend_from_slice(&UNKNOWN_SIZE);
    let segment_start = out.len() as u64;

    let mut info = Vec::new();
    uint(&mut info, id::TIMESTAMP_SCALE, TIMESTAMP_SCALE_NS);
    let since_origin_ns = (spec.epoch_us as i128 - DATE_UTC_ORIGIN_S as i128 * 1_000_000) * 1000;
    element(
        &mut info,
        id::DATE_UTC,
        &(since_origin_ns as i64).to_be_bytes(),
    );
    string(&mut info, id::MUXING_APP, "camd");
    string(
        &mut info,
        id::WRITING_APP,
        concat!("camd ", env!("CARGO_PKG_VERSION")),
    );
    string(&mut info, id::TITLE, &spec.name);
    let duration_in_info = info.len();
    void(&mut info, DURATION_BYTES);
    let mut info_el = Vec::new();
    put_id(&mut info_el, id::INFO);
    put_size(&mut info_el, info.len() as u64);
    let info_header = info_el.len();
    info_el.extend_from_slice(&info);

    let mut tracks = Vec::new();
    master(&mut tracks, id::TRACKS, |t| {
        master(t, id::TRACK_ENTRY, |e| {
            uint(e, id::TRACK_NUMBER, TRACK);
            uint(e, id::TRACK_UID, track_uid(spec));
            uint(e, id::TRACK_TYPE, 1);
            uint(e, id::FLAG_LACING, 0);
            if let Some(ns) = spec.frame_period_ns {
                uint(e, id::DEFAULT_DURATION, ns);
            }
            string(e, id::NAME, &spec.name);
            string(e, id::CODEC_ID, spec.codec.codec_id());
            master(e, id::VIDEO, |v| {
                uint(v, id::PIXEL_WIDTH, spec.width as u64);
                uint(v, id::PIXEL_HEIGHT, spec.height as u64);
            });
        });
    });

    let mut tags = Vec::new();
    master(&mut tags, id::TAGS, |t| {
        master(t, id::TAG, |tag| {
            master(tag, id::TARGETS, |_| {});
            for (name, value) in &spec.tags {
                master(tag, id::SIMPLE_TAG, |s| {
                    string(s, id::TAG_NAME, name);
                    string(s, id::TAG_STRING, value);
                });
            }
        });
    });

    // SeekHead: Info, Tracks, Tags at their positions after it; a Void for the Cues' entry.
    let head_len = {
        // Fixed-size entries: the SeekHead's length does not depend on the positions.
        let mut probe = Vec::new();
        seek_entry(&mut probe, id::INFO, 0);
        seek_entry(&mut probe, id::TRACKS, 0);
        seek_entry(&mut probe, id::TAGS, 0);
        void(&mut probe, CUES_SEEK_BYTES);
        let mut el = Vec::new();
        element(&mut el, id::SEEK_HEAD, &probe);
        el.len() as u64
    };
    let info_at = head_len;
    let tracks_at = info_at + info_el.len() as u64;
    let tags_at = tracks_at + tracks.len() as u64;
    let mut entries = Vec::new();
    seek_entry(&mut entries, id::INFO, info_at);
    seek_entry(&mut entries, id::TRACKS, tracks_at);
    seek_entry(&mut entries, id::TAGS, tags_at);
    let cues_seek_in_head = entries.len();
    void(&mut entries, CUES_SEEK_BYTES);
    let mut seek_head = Vec::new();
    put_id(&mut seek_head, id::SEEK_HEAD);
    put_size(&mut seek_head, entries.len() as u64);
    let seek_head_header = seek_head.len();
    seek_head.extend_from_slice(&entries);
    debug_assert_eq!(seek_head.len() as u64, head_len);

    let layout = Layout {
        segment_size_at,
        segment_start,
        cues_seek_at: segment_start + (seek_head_header + cues_seek_in_head) as u64,
        duration_at: segment_start + info_at + (info_header + duration_in_info) as u64,
    };
    out.extend_from_slice(&seek_head);
    out.extend_from_slice(&info_el);
    out.extend_from_slice(&tracks);
    out.extend_from_slice(&tags);
    (out, layout)
}

/// A track UID that differs between files (non-zero, as the specification requires).
fn track_uid(spec: &TrackSpec) -> u64 {
    let seed = xxhash_rust::xxh3::xxh3_64(format!("{}/{}", spec.name, spec.epoch_us).as_bytes());
    seed.max(1)
}

/// A cluster's header: id, unknown size, Timestamp.
fn cluster_head(timestamp: u64) -> (Vec<u8>, usize) {
    let mut out = Vec::with_capacity(24);
    put_id(&mut out, id::CLUSTER);
    let size_at = out.len();
    out.extend_from_slice(&UNKNOWN_SIZE);
    uint(&mut out, id::TIMESTAMP, timestamp);
    (out, size_at)
}

/// A SimpleBlock's header for a frame of `len` bytes at `offset` units from its cluster.
fn block_head(out: &mut Vec<u8>, offset: i16, len: usize) {
    out.clear();
    put_id(out, id::SIMPLE_BLOCK);
    put_size(out, 4 + len as u64);
    out.push(0x80 | TRACK as u8);
    out.extend_from_slice(&offset.to_be_bytes());
    // Keyframe: every JPEG stands alone.
    out.push(0x80);
}

/// The Cues element for clusters at `(time, position)`.
pub fn cues(points: &[(u64, u64)]) -> Vec<u8> {
    let mut out = Vec::new();
    master(&mut out, id::CUES, |c| {
        for &(time, position) in points {
            master(c, id::CUE_POINT, |p| {
                uint(p, id::CUE_TIME, time);
                master(p, id::CUE_TRACK_POSITIONS, |t| {
                    uint(t, id::CUE_TRACK, TRACK);
                    uint(t, id::CUE_CLUSTER_POSITION, position);
                });
            });
        }
    });
    out
}

// ---- the file writer ----------------------------------------------------------------------

/// The cluster being written.
#[derive(Debug, Clone, Copy)]
pub struct OpenCluster {
    /// File offset of the cluster element.
    pub at: u64,
    /// File offset of its 8-byte size field.
    pub size_at: u64,
    /// Its timestamp (units).
    pub timestamp: u64,
}

/// What a reader found of a file whose writer stopped, for [`MkvFile::resume`].
#[derive(Debug)]
pub struct Resumed {
    pub layout: Layout,
    /// End of the last complete block.
    pub len: u64,
    /// The last cluster (its size not yet written).
    pub cluster: Option<OpenCluster>,
    pub cue_points: Vec<(u64, u64)>,
    pub last_time: Option<u64>,
    pub frame_period_units: u64,
    pub frames: u64,
}

/// One Matroska file being written: positions and clusters, on an open file.
#[derive(Debug)]
pub struct MkvFile {
    file: File,
    layout: Layout,
    /// Bytes in the file (where the next write goes).
    len: u64,
    cluster: Option<OpenCluster>,
    /// `(time, position in the segment)` of every cluster, for the Cues.
    cue_points: Vec<(u64, u64)>,
    last_time: Option<u64>,
    frame_period_units: u64,
    frames: u64,
    head: Vec<u8>,
}

impl MkvFile {
    /// Writes the file's head to `file` (empty, at offset 0).
    pub fn create(mut file: File, spec: &TrackSpec) -> io::Result<MkvFile> {
        let (head, layout) = file_head(spec);
        file.write_all(&head)?;
        Ok(MkvFile {
            file,
            layout,
            len: head.len() as u64,
            cluster: None,
            cue_points: Vec::new(),
            last_time: None,
            frame_period_units: spec.frame_period_ns.unwrap_or(0) / TIMESTAMP_SCALE_NS,
            frames: 0,
            head: Vec::with_capacity(BLOCK_HEADER_MAX),
        })
    }

    /// Picks up a file whose writer stopped: everything up to `state.len` is complete blocks.
    pub fn resume(file: File, state: Resumed) -> MkvFile {
        MkvFile {
            file,
            layout: state.layout,
            len: state.len,
            cluster: state.cluster,
            cue_points: state.cue_points,
            last_time: state.last_time,
            frame_period_units: state.frame_period_units,
            frames: state.frames,
            head: Vec::with_capacity(BLOCK_HEADER_MAX),
        }
    }

    pub fn len(&self) -> u64 {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.frames == 0
    }

    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Clusters begun so far.
    pub fn clusters(&self) -> usize {
        self.cue_points.len()
    }

    pub fn file(&self) -> &File {
        &self.file
    }

    /// Bytes a frame of `len` bytes adds at most (its block, a new cluster's header).
    pub fn cost(len: usize) -> u64 {
        (len + BLOCK_HEADER_MAX + 24) as u64
    }

    /// Appends one frame at `time` (units since the epoch), given as pieces. On an error the
    /// file may end in a partial block: [`MkvFile::cut_back`] removes it.
    pub fn write_frame(&mut self, time: u64, pieces: &[&[u8]]) -> io::Result<()> {
        let cluster = match self.cluster {
            Some(c) if time >= c.timestamp && time - c.timestamp < CLUSTER_UNITS => c,
            _ => {
                self.close_cluster()?;
                let (head, size_at) = cluster_head(time);
                self.file.write_all(&head)?;
                let cluster = OpenCluster {
                    at: self.len,
                    size_at: self.len + size_at as u64,
                    timestamp: time,
                };
                self.cluster = Some(cluster);
                self.cue_points
                    .push((time, self.len - self.layout.segment_start));
                self.len += head.len() as u64;
                cluster
            }
        };
        let len: usize = pieces.iter().map(|p| p.len()).sum();
        let mut head = std::mem::take(&mut self.head);
        block_head(&mut head, (time - cluster.timestamp) as i16, len);
        let mut slices = Vec::with_capacity(pieces.len() + 1);
        slices.push(IoSlice::new(&head));
        slices.extend(pieces.iter().map(|p| IoSlice::new(p)));
        let written = write_all_vectored(&mut self.file, &mut slices);
        let total = (head.len() + len) as u64;
        self.head = head;
        written?;
        self.len += total;
        self.frames += 1;
        self.last_time = Some(time);
        Ok(())
    }

    /// Truncates the file to its last complete block (after a failed write).
    pub fn cut_back(&mut self) -> io::Result<()> {
        self.file.set_len(self.len)
    }

    /// Fills in the open cluster's size.
    fn close_cluster(&mut self) -> io::Result<()> {
        if let Some(c) = self.cluster.take() {
            let size = self.len - (c.size_at + 8);
            self.file.write_all_at(&size8(size), c.size_at)?;
        }
        Ok(())
    }

    /// Closes the file: the open cluster's size, the Cues (skipped if there is no room for
    /// them: the file stays playable without), Duration, the Segment's size.
    pub fn finish(mut self, sync: bool) -> io::Result<File> {
        self.close_cluster()?;
        let cues = cues(&self.cue_points);
        let cues_at = self.len;
        // Positioned writes: a resumed file's offset is not at its end.
        match self.file.write_all_at(&cues, cues_at) {
            Ok(()) => {
                self.len += cues.len() as u64;
                let seek = cues_seek(cues_at - self.layout.segment_start);
                debug_assert_eq!(seek.len(), CUES_SEEK_BYTES);
                self.file.write_all_at(&seek, self.layout.cues_seek_at)?;
            }
            Err(e) if is_disk_full(&e) => self.file.set_len(cues_at)?,
            Err(e) => return Err(e),
        }
        // Segment time starts at the epoch: the duration runs to the end of the last frame.
        if let Some(last) = self.last_time {
            let mut duration = Vec::with_capacity(DURATION_BYTES);
            float(
                &mut duration,
                id::DURATION,
                (last + self.frame_period_units.max(1)) as f64,
            );
            self.file.write_all_at(&duration, self.layout.duration_at)?;
        }
        let segment = self.len - self.layout.segment_start;
        self.file
            .write_all_at(&size8(segment), self.layout.segment_size_at)?;
        if sync {
            self.file.sync_all()?;
        }
        Ok(self.file)
    }
}

/// Whether an I/O error means the filesystem has no room.
pub fn is_disk_full(e: &io::Error) -> bool {
    matches!(e.raw_os_error(), Some(libc::ENOSPC) | Some(libc::EDQUOT))
}

/// `write_all` for pieces: `writev` until every byte is written.
fn write_all_vectored(file: &mut File, mut slices: &mut [IoSlice<'_>]) -> io::Result<()> {
    IoSlice::advance_slices(&mut slices, 0);
    while !slices.is_empty() {
        match file.write_vectored(slices) {
            Ok(0) => return Err(io::ErrorKind::WriteZero.into()),
            Ok(n) => IoSlice::advance_slices(&mut slices, n),
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_shortest_and_reserved_ones_are_eight_bytes() {
        let enc = |v| {
            let mut out = Vec::new();
            put_size(&mut out, v);
            out
        };
        assert_eq!(enc(0), [0x80]);
        assert_eq!(enc(126), [0xFE]);
        // 127 would be all ones in one byte (reserved): two bytes.
        assert_eq!(enc(127), [0x40, 0x7F]);
        assert_eq!(enc(300), [0x41, 0x2C]);
        assert_eq!(size8(5), [0x01, 0, 0, 0, 0, 0, 0, 5]);
        assert_eq!(cues_seek(123).len(), CUES_SEEK_BYTES);
        let mut v = Vec::new();
        void(&mut v, CUES_SEEK_BYTES);
        assert_eq!(v.len(), CUES_SEEK_BYTES);
    }
}
