//! Reading camd's Matroska files back: `camd record check FILE [--repair]` and
//! `camd record export FILE --out DIR`.
//!
//! [`scan`] walks a file's elements without trusting any size: a size past the end of the file
//! is a cut-off file, an unknown size (the open cluster, the open Segment) runs to the next
//! top-level element or the end. It lists every complete block (its time, its bytes' place),
//! the clusters and the reserved fields, so that [`repair`] can close a file whose writer died
//! exactly as the writer would have ([`MkvFile::finish`]): cut the partial block, fill in the
//! sizes, write the Cues and the Duration.

use std::fs::{File, OpenOptions};
use std::io;
use std::path::{Path, PathBuf};

use serde::Serialize;
use thiserror::Error;

use super::mkv::{
    self, CUES_SEEK_BYTES, Codec, DURATION_BYTES, Layout, MkvFile, OpenCluster, Resumed,
    TIMESTAMP_SCALE_NS, id,
};

#[derive(Debug, Error)]
pub enum CheckError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: io::Error },
    #[error("{path}: not a Matroska file camd can read: {why}")]
    Format { path: PathBuf, why: String },
    #[error("{path}: cannot repair: {why}")]
    Unrepairable { path: PathBuf, why: String },
}

/// One complete block.
#[derive(Debug, Clone, Copy)]
pub struct Block {
    /// Units since the epoch.
    pub time: u64,
    /// File offset and length of the frame's bytes.
    pub data_at: u64,
    pub data_len: u64,
}

/// What [`scan`] finds.
#[derive(Debug)]
pub struct Scan {
    pub file_len: u64,
    pub codec: Option<Codec>,
    pub codec_id: String,
    pub width: u64,
    pub height: u64,
    pub timestamp_scale_ns: u64,
    pub frame_period_ns: Option<u64>,
    pub blocks: Vec<Block>,
    /// `(time, cluster element offset, size field offset, size known)`; the size field's
    /// offset is `None` unless it has the 8 bytes camd reserves (only those can be patched).
    pub clusters: Vec<(u64, u64, Option<u64>, bool)>,
    /// The reserved fields, if the file has camd's layout.
    pub layout: Option<Layout>,
    /// Segment-wide tags (name, value).
    pub tags: Vec<(String, String)>,
    pub segment_size_known: bool,
    pub has_cues: bool,
    /// End of the last complete element or block: bytes after it are a cut-off write.
    pub complete_end: u64,
}

impl Scan {
    pub fn closed(&self) -> bool {
        self.segment_size_known && self.has_cues && self.clusters.iter().all(|c| c.3)
    }
}

fn read_vint(buf: &[u8], at: usize) -> Option<(u64, usize, bool)> {
    let first = *buf.get(at)?;
    if first == 0 {
        return None;
    }
    let len = first.leading_zeros() as usize + 1;
    let bytes = buf.get(at..at + len)?;
    let mut value = (first as u64) & (0xFF >> len);
    for &b in &bytes[1..] {
        value = (value << 8) | b as u64;
    }
    let unknown = value == (1u64 << (7 * len)) - 1;
    Some((value, len, unknown))
}

fn read_id(buf: &[u8], at: usize) -> Option<(u32, usize)> {
    let first = *buf.get(at)?;
    if first == 0 {
        return None;
    }
    let len = first.leading_zeros() as usize + 1;
    if len > 4 {
        return None;
    }
    let bytes = buf.get(at..at + len)?;
    Some((bytes.iter().fold(0u32, |v, &b| (v << 8) | b as u32), len))
}

/// An element header at `at`: id, data start, size (`None`: unknown), or `None` if cut off.
fn header(buf: &[u8], at: usize) -> Option<(u32, usize, Option<u64>)> {
    let (id, id_len) = read_id(buf, at)?;
    let (size, size_len, unknown) = read_vint(buf, at + id_len)?;
    Some((id, at + id_len + size_len, (!unknown).then_some(size)))
}

fn uint_of(body: &[u8]) -> u64 {
    body.iter().take(8).fold(0u64, |v, &b| (v << 8) | b as u64)
}

/// Children of a master element's body `[start, end)`: `(id, element start, data start, data
/// end)`; stops at the first that does not fit.
fn children(buf: &[u8], start: usize, end: usize) -> Vec<(u32, usize, usize, usize)> {
    let mut out = Vec::new();
    let mut at = start;
    while at < end {
        let Some((id, data, Some(size))) = header(buf, at) else {
            break;
        };
        let Some(stop) = data.checked_add(size as usize).filter(|&s| s <= end) else {
            break;
        };
        out.push((id, at, data, stop));
        at = stop;
    }
    out
}

const TOP_LEVEL: [u32; 8] = [
    id::SEEK_HEAD,
    id::INFO,
    id::TRACKS,
    id::TAGS,
    id::CLUSTER,
    id::CUES,
    id::VOID,
    0x1043_A770, // Chapters
];

/// Reads a file's structure (the frames' bytes are not looked at).
pub fn scan_bytes(buf: &[u8], path: &Path) -> Result<Scan, CheckError> {
    let format = |why: &str| CheckError::Format {
        path: path.to_owned(),
        why: why.to_owned(),
    };
    let (ebml, ebml_data, ebml_size) = header(buf, 0).ok_or_else(|| format("no EBML header"))?;
    if ebml != id::EBML {
        return Err(format("no EBML header"));
    }
    let ebml_end =
        ebml_data + ebml_size.ok_or_else(|| format("EBML header of unknown size"))? as usize;
    let doc_type = children(buf, ebml_data, ebml_end.min(buf.len()))
        .into_iter()
        .find(|c| c.0 == id::DOC_TYPE)
        .map(|c| String::from_utf8_lossy(&buf[c.2..c.3]).into_owned());
    if doc_type.as_deref() != Some("matroska") {
        return Err(format("DocType is not matroska"));
    }
    let (segment, seg_data, seg_size) =
        header(buf, ebml_end).ok_or_else(|| format("no Segment"))?;
    if segment != id::SEGMENT {
        return Err(format("no Segment after the EBML header"));
    }
    let size_field_len = seg_data - ebml_end - 4;
    let seg_end = seg_size
        .map(|s| (seg_data as u64 + s).min(buf.len() as u64) as usize)
        .unwrap_or(buf.len());
    let mut scan = Scan {
        file_len: buf.len() as u64,
        codec: None,
        codec_id: String::new(),
        width: 0,
        height: 0,
        timestamp_scale_ns: 1_000_000,
        frame_period_ns: None,
        blocks: Vec::new(),
        clusters: Vec::new(),
        layout: None,
        tags: Vec::new(),
        segment_size_known: seg_size.is_some(),
        has_cues: false,
        complete_end: seg_data as u64,
    };
    let (mut cues_seek_at, mut duration_at) = (None, None);
    let mut at = seg_data;
    while at < seg_end {
        let Some((el, data, size)) = header(buf, at) else {
            break;
        };
        let end = match size {
            Some(s) => match data.checked_add(s as usize) {
                Some(e) if e <= seg_end => e,
                // Cut off inside this element: a cluster keeps its complete blocks.
                _ if el == id::CLUSTER => seg_end,
                _ => break,
            },
            None if el == id::CLUSTER => seg_end,
            None => break,
        };
        match el {
            id::SEEK_HEAD => {
                for (child, start, _, cend) in children(buf, data, end) {
                    if child == id::VOID && cend - start == CUES_SEEK_BYTES {
                        cues_seek_at = Some(start as u64);
                    }
                }
            }
            id::INFO => {
                for (child, start, cdata, cend) in children(buf, data, end) {
                    match child {
                        id::TIMESTAMP_SCALE => scan.timestamp_scale_ns = uint_of(&buf[cdata..cend]),
                        id::VOID if cend - start == DURATION_BYTES => {
                            duration_at = Some(start as u64)
                        }
                        _ => {}
                    }
                }
            }
            id::TAGS => {
                for (tag, _, tdata, tend) in children(buf, data, end) {
                    if tag != id::TAG {
                        continue;
                    }
                    for (simple, _, sdata, send) in children(buf, tdata, tend) {
                        if simple != id::SIMPLE_TAG {
                            continue;
                        }
                        let (mut name, mut value) = (String::new(), String::new());
                        for (field, _, fdata, fend) in children(buf, sdata, send) {
                            let text = String::from_utf8_lossy(&buf[fdata..fend]).into_owned();
                            match field {
                                id::TAG_NAME => name = text,
                                id::TAG_STRING => value = text,
                                _ => {}
                            }
                        }
                        scan.tags.push((name, value));
                    }
                }
            }
            id::TRACKS => {
                for (entry, _, edata, eend) in children(buf, data, end) {
                    if entry != id::TRACK_ENTRY {
                        continue;
                    }
                    for (child, _, cdata, cend) in children(buf, edata, eend) {
                        match child {
                            id::CODEC_ID => {
                                scan.codec_id = String::from_utf8_lossy(&buf[cdata..cend]).into();
                                scan.codec = Codec::from_codec_id(&scan.codec_id);
                            }
                            id::DEFAULT_DURATION => {
                                scan.frame_period_ns = Some(uint_of(&buf[cdata..cend]))
                            }
                            id::VIDEO => {
                                for (v, _, vdata, vend) in children(buf, cdata, cend) {
                                    match v {
                                        id::PIXEL_WIDTH => scan.width = uint_of(&buf[vdata..vend]),
                                        id::PIXEL_HEIGHT => {
                                            scan.height = uint_of(&buf[vdata..vend])
                                        }
                                        _ => {}
                                    }
                                }
                            }
                            _ => {}
                        }
                    }
                }
            }
            id::CLUSTER => {
                let known = size.is_some() && data + size.unwrap_or(0) as usize == end;
                let mut time = None;
                let mut inner = data;
                // Why the walk through the cluster stopped: its end, the next top-level
                // element (a cluster of unknown size), or a child cut off.
                let mut cut = false;
                while inner < end {
                    let Some((child, cdata, Some(csize))) = header(buf, inner) else {
                        cut = true;
                        break;
                    };
                    if size.is_none() && TOP_LEVEL.contains(&child) {
                        break;
                    }
                    let Some(cend) = cdata.checked_add(csize as usize).filter(|&e| e <= end) else {
                        cut = true;
                        break;
                    };
                    match child {
                        id::TIMESTAMP => time = Some(uint_of(&buf[cdata..cend])),
                        id::SIMPLE_BLOCK if cend - cdata >= 4 => {
                            let rel = i16::from_be_bytes([buf[cdata + 1], buf[cdata + 2]]);
                            scan.blocks.push(Block {
                                time: time.unwrap_or(0).saturating_add_signed(rel as i64),
                                data_at: (cdata + 4) as u64,
                                data_len: (cend - cdata - 4) as u64,
                            });
                        }
                        _ => {}
                    }
                    inner = cend;
                }
                let size_at = (data - at - 4 == 8).then_some((data - 8) as u64);
                scan.clusters
                    .push((time.unwrap_or(0), at as u64, size_at, known && !cut));
                scan.complete_end = inner as u64;
                if cut {
                    break;
                }
                at = inner;
                continue;
            }
            id::CUES => scan.has_cues = true,
            _ => {}
        }
        if el != id::CLUSTER {
            scan.complete_end = end as u64;
        }
        at = end;
    }
    if let (Some(cues_seek_at), Some(duration_at), 8) = (cues_seek_at, duration_at, size_field_len)
    {
        scan.layout = Some(Layout {
            segment_size_at: (ebml_end + 4) as u64,
            segment_start: seg_data as u64,
            cues_seek_at,
            duration_at,
        });
    }
    Ok(scan)
}

/// What `camd record check` reports.
#[derive(Debug, Serialize)]
pub struct Report {
    pub file: String,
    pub codec: String,
    pub width: u64,
    pub height: u64,
    pub frames: usize,
    pub first_frame: Option<u32>,
    pub last_frame: Option<u32>,
    /// Runs of frame numbers missing between recorded frames: `[first, last]`.
    pub gaps: Vec<[u32; 2]>,
    /// Indices of blocks whose JPEG does not decode (or has no camd Exif frame number).
    pub bad_frames: Vec<usize>,
    pub duration_s: f64,
    /// Sizes, Cues and Duration written (the writer finished the file).
    pub closed: bool,
    /// Bytes after the last complete block (a write cut off).
    pub cut_off_bytes: u64,
}

impl Report {
    pub fn ok(&self) -> bool {
        self.closed && self.bad_frames.is_empty() && self.cut_off_bytes == 0
    }

    pub fn summary(&self) -> String {
        let frames = match (self.first_frame, self.last_frame) {
            (Some(a), Some(b)) => format!("frames {a}..={b}"),
            _ => "no frames".into(),
        };
        let mut line = format!(
            "{}: {} {}x{}, {} blocks ({frames}), {:.3} s",
            self.file, self.codec, self.width, self.height, self.frames, self.duration_s
        );
        if !self.gaps.is_empty() {
            line.push_str(&format!(", gaps {:?}", self.gaps));
        }
        if !self.bad_frames.is_empty() {
            line.push_str(&format!(", {} frames do not decode", self.bad_frames.len()));
        }
        if self.closed {
            line.push_str(", closed");
        } else {
            line.push_str(", NOT closed (the writer stopped): run with --repair");
        }
        if self.cut_off_bytes > 0 {
            line.push_str(&format!(
                ", {} bytes of a cut-off write",
                self.cut_off_bytes
            ));
        }
        line
    }
}

/// The frame number camd's Exif gives a JPEG ("port P frame F" in ImageDescription).
pub fn exif_frame(jpeg: &[u8]) -> Option<u32> {
    // The APP1 segment right after SOI.
    if jpeg.get(..4)? != [0xFF, 0xD8, 0xFF, 0xE1] {
        return None;
    }
    let len = u16::from_be_bytes([jpeg[4], jpeg[5]]) as usize;
    let app1 = jpeg.get(4..4 + len)?;
    let key = b" frame ";
    let at = app1.windows(key.len()).position(|w| w == key)? + key.len();
    let digits: Vec<u8> = app1[at..]
        .iter()
        .copied()
        .take_while(u8::is_ascii_digit)
        .collect();
    std::str::from_utf8(&digits).ok()?.parse().ok()
}

fn open_map(path: &Path) -> Result<(File, memmap2::Mmap), CheckError> {
    let io_err = |source| CheckError::Io {
        path: path.to_owned(),
        source,
    };
    let file = File::open(path).map_err(io_err)?;
    // SAFETY: a read-only private map of a file camd does not write while it is checked
    // (it is not being recorded: `check` is offline).
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(io_err)?;
    Ok((file, map))
}

/// Checks a file: structure, every frame's JPEG decoded, frame numbers in order.
pub fn check(path: &Path) -> Result<Report, CheckError> {
    let (_file, map) = open_map(path)?;
    let scan = scan_bytes(&map, path)?;
    let mut numbers = Vec::with_capacity(scan.blocks.len());
    let mut bad_frames = Vec::new();
    for (index, block) in scan.blocks.iter().enumerate() {
        let jpeg = &map[block.data_at as usize..(block.data_at + block.data_len) as usize];
        let decodes = jpeg_decoder::Decoder::new(jpeg).decode().is_ok();
        match exif_frame(jpeg) {
            Some(n) if decodes => numbers.push(n),
            _ => bad_frames.push(index),
        }
    }
    let mut gaps = Vec::new();
    for pair in numbers.windows(2) {
        let step = pair[1].wrapping_sub(pair[0]);
        if step != 1 {
            gaps.push([pair[0].wrapping_add(1), pair[1].wrapping_sub(1)]);
        }
    }
    let duration_s = match (scan.blocks.first(), scan.blocks.last()) {
        (Some(a), Some(b)) => {
            (b.time - a.time) as f64 * scan.timestamp_scale_ns as f64 / 1e9
                + scan.frame_period_ns.unwrap_or(0) as f64 / 1e9
        }
        _ => 0.0,
    };
    Ok(Report {
        file: path.display().to_string(),
        codec: scan.codec_id.clone(),
        width: scan.width,
        height: scan.height,
        frames: scan.blocks.len(),
        first_frame: numbers.first().copied(),
        last_frame: numbers.last().copied(),
        gaps,
        bad_frames,
        duration_s,
        closed: scan.closed(),
        cut_off_bytes: scan.file_len - scan.complete_end,
    })
}

/// Closes a file whose writer stopped, in place: the cut-off write removed, every cluster's
/// size, the Cues, the Duration and the Segment's size written. A closed file is left alone.
pub fn repair(path: &Path) -> Result<bool, CheckError> {
    let unrepairable = |why: &str| CheckError::Unrepairable {
        path: path.to_owned(),
        why: why.to_owned(),
    };
    let io_err = |source| CheckError::Io {
        path: path.to_owned(),
        source,
    };
    let scan = {
        let (_file, map) = open_map(path)?;
        scan_bytes(&map, path)?
    };
    if scan.closed() && scan.complete_end == scan.file_len {
        return Ok(false);
    }
    let layout = scan
        .layout
        .ok_or_else(|| unrepairable("its head is not camd's (no reserved Cues and Duration)"))?;
    if scan.timestamp_scale_ns != TIMESTAMP_SCALE_NS {
        return Err(unrepairable("its TimestampScale is not camd's"));
    }
    if scan.has_cues {
        return Err(unrepairable("it has Cues but is not closed"));
    }
    // Every cluster but the last had its size written when the next began; any that did not
    // gets it here, the last one through the writer's own close. Only camd's 8-byte size
    // fields can be filled in place: anything else is refused before the file is touched.
    let mut cue_points = Vec::with_capacity(scan.clusters.len());
    let mut patches = Vec::new();
    let mut open = None;
    for (i, &(time, at, size_at, known)) in scan.clusters.iter().enumerate() {
        cue_points.push((time, at - layout.segment_start));
        let last = i + 1 == scan.clusters.len();
        match size_at {
            Some(size_at) if last => {
                open = Some(OpenCluster {
                    at,
                    size_at,
                    timestamp: time,
                })
            }
            Some(size_at) if !known => {
                let next = scan.clusters[i + 1].1;
                patches.push((size_at, mkv::size8(next - size_at - 8)));
            }
            _ if known && !last => {}
            _ => {
                return Err(unrepairable(
                    "a cluster's size field is not the 8 bytes camd reserves",
                ));
            }
        }
    }
    let file = OpenOptions::new().write(true).open(path).map_err(io_err)?;
    file.set_len(scan.complete_end).map_err(io_err)?;
    for (at, size) in patches {
        use std::os::unix::fs::FileExt;
        file.write_all_at(&size, at).map_err(io_err)?;
    }
    let period_units = scan.frame_period_ns.unwrap_or(0) / TIMESTAMP_SCALE_NS;
    let writer = MkvFile::resume(
        file,
        Resumed {
            layout,
            len: scan.complete_end,
            cluster: open,
            cue_points,
            last_time: scan.blocks.last().map(|b| b.time),
            frame_period_units: period_units,
            frames: scan.blocks.len() as u64,
        },
    );
    writer.finish(true).map_err(io_err)?;
    Ok(true)
}

/// What `camd record export` wrote.
#[derive(Debug, Serialize)]
pub struct ExportedFrame {
    pub file: String,
    pub frame: Option<u32>,
    /// Seconds since the file's epoch (DateUTC).
    pub time_s: f64,
    pub width: usize,
    pub height: usize,
    /// JP4 only: the Bayer pattern of the top-left 2×2 cell, e.g. "GRBG".
    pub bayer: Option<String>,
}

/// Writes every frame of a file into `out`: MJPEG frames as the JPEG files they are, JP4
/// frames as 16-bit greyscale PNGs of the Bayer mosaic (the 8-bit JP4 sample × 257), and an
/// index `frames.json`.
pub fn export(path: &Path, out: &Path) -> Result<Vec<ExportedFrame>, CheckError> {
    let (_file, map) = open_map(path)?;
    let scan = scan_bytes(&map, path)?;
    let bayer = scan.tag(super::TAG_BAYER).map(str::to_owned);
    let io_err = |p: &Path, source| CheckError::Io {
        path: p.to_owned(),
        source,
    };
    std::fs::create_dir_all(out).map_err(|e| io_err(out, e))?;
    let mut index = Vec::with_capacity(scan.blocks.len());
    for (i, block) in scan.blocks.iter().enumerate() {
        let jpeg = &map[block.data_at as usize..(block.data_at + block.data_len) as usize];
        let frame = exif_frame(jpeg);
        let stem = match frame {
            Some(n) => format!("frame-{n:010}"),
            None => format!("block-{i:06}"),
        };
        let time_s = block.time as f64 * scan.timestamp_scale_ns as f64 / 1e9;
        let (name, width, height, pattern) =
            match scan.codec {
                Some(Codec::Jp4) => {
                    let mut decoder = jpeg_decoder::Decoder::new(jpeg);
                    let pixels = decoder.decode().map_err(|e| CheckError::Format {
                        path: path.to_owned(),
                        why: format!("block {i}: JP4 frame does not decode: {e}"),
                    })?;
                    let info = decoder.info().ok_or_else(|| CheckError::Format {
                        path: path.to_owned(),
                        why: format!("block {i}: JP4 frame has no header"),
                    })?;
                    let (w, h) = (info.width as usize, info.height as usize);
                    let mut mosaic = Vec::with_capacity(w * h);
                    crate::hw::cmprs::jp4_unshuffle(&pixels, w, h, &mut mosaic);
                    let wide: Vec<u16> = mosaic.iter().map(|&v| v as u16 * 257).collect();
                    let png = crate::formats::png::encode_gray16(w as u32, h as u32, &wide)
                        .map_err(|e| CheckError::Format {
                            path: path.to_owned(),
                            why: e.to_string(),
                        })?;
                    let name = format!("{stem}.png");
                    std::fs::write(out.join(&name), png).map_err(|e| io_err(out, e))?;
                    (name, w, h, bayer.clone())
                }
                _ => {
                    let name = format!("{stem}.jpg");
                    std::fs::write(out.join(&name), jpeg).map_err(|e| io_err(out, e))?;
                    (name, scan.width as usize, scan.height as usize, None)
                }
            };
        index.push(ExportedFrame {
            file: name,
            frame,
            time_s,
            width,
            height,
            bayer: pattern,
        });
    }
    let index_path = out.join("frames.json");
    let json =
        serde_json::to_vec_pretty(&index).map_err(|e| io_err(&index_path, io::Error::other(e)))?;
    std::fs::write(&index_path, json).map_err(|e| io_err(&index_path, e))?;
    Ok(index)
}

impl Scan {
    /// A segment-wide tag's value.
    pub fn tag(&self, name: &str) -> Option<&str> {
        self.tags
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::mkv::TrackSpec;

    fn spec() -> TrackSpec {
        TrackSpec {
            codec: Codec::Mjpeg,
            width: 64,
            height: 48,
            name: "test".into(),
            frame_period_ns: Some(100_000_000),
            epoch_us: 1_700_000_000_000_000,
            tags: vec![(crate::record::TAG_PORT.into(), "0".into())],
        }
    }

    /// A file as a writer leaves it when it dies: 25 frames at 10 fps (3 clusters), the last
    /// cluster open, no Cues; and the end offset of each block.
    fn unfinished(dir: &Path) -> (Vec<u8>, Vec<u64>) {
        let path = dir.join("open.mkv");
        let mut mkv = MkvFile::create(File::create(&path).unwrap(), &spec()).unwrap();
        let mut ends = Vec::new();
        for i in 0..25u64 {
            let frame = vec![i as u8; 40 + (i as usize * 7) % 90];
            mkv.write_frame(i * 1000, &[&frame[..10], &frame[10..]])
                .unwrap();
            ends.push(mkv.len());
        }
        (std::fs::read(&path).unwrap(), ends)
    }

    #[test]
    fn a_file_cut_at_any_byte_keeps_its_complete_blocks_and_repairs() {
        let dir = tempfile::tempdir().unwrap();
        let (bytes, ends) = unfinished(dir.path());
        let head = ends[0] as usize - 60;
        for cut in (head..=bytes.len()).step_by(13).chain([bytes.len()]) {
            let path = dir.path().join("cut.mkv");
            std::fs::write(&path, &bytes[..cut]).unwrap();
            let complete = ends.iter().filter(|&&e| e as usize <= cut).count();
            let scan = scan_bytes(&bytes[..cut], &path).unwrap();
            assert_eq!(scan.blocks.len(), complete, "cut at {cut}");
            assert!(!scan.closed());
            assert!(repair(&path).unwrap(), "cut at {cut}");
            let closed = std::fs::read(&path).unwrap();
            let again = scan_bytes(&closed, &path).unwrap();
            assert!(again.closed(), "cut at {cut}");
            assert_eq!(again.blocks.len(), complete, "cut at {cut}");
            assert_eq!(again.complete_end, closed.len() as u64);
            assert!(!repair(&path).unwrap(), "a closed file is left alone");
            // The frames' bytes survive: block i is frame i.
            for (i, block) in again.blocks.iter().enumerate() {
                let data =
                    &closed[block.data_at as usize..(block.data_at + block.data_len) as usize];
                assert!(
                    data.iter().all(|&b| b == i as u8),
                    "cut at {cut}, block {i}"
                );
                assert_eq!(block.time, i as u64 * 1000);
            }
        }
    }

    #[test]
    fn junk_is_a_format_error_not_a_panic() {
        let path = Path::new("junk.mkv");
        for junk in [
            &b""[..],
            b"\x1a\x45\xdf",
            b"\x1a\x45\xdf\xa3\x88",
            &[0xFF; 64],
            &[0x01; 64],
        ] {
            assert!(scan_bytes(junk, path).is_err());
        }
        let dir = tempfile::tempdir().unwrap();
        let (bytes, _) = unfinished(dir.path());
        let mut flipped = bytes.clone();
        for i in (0..flipped.len()).step_by(7) {
            flipped[i] ^= 0x5A;
            let _ = scan_bytes(&flipped, path);
        }
    }
}
