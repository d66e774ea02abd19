//! ROS 2 CDR (and ROS 1) decoders for the handful of message types the converter reads.
//!
//! Both wire formats are decoded by hand: each decoder reads exactly the fields the converter
//! needs, in order, and skips the rest. CDR (ROS 2): a 4-byte encapsulation header (little or
//! big endian), primitives aligned to their size relative to the end of that header, strings as
//! a u32 length that counts a trailing NUL. ROS 1: little endian, no alignment, strings without
//! NUL, and a `seq` field in every `Header`.

use bytes::Bytes;

use crate::messages::{
    CameraInfo, CompressedImage, Header, Image, JointState, Message, MessageKind, PoseStamped,
    RawPose, StdString, TfMessage, TransformStamped,
};

/// The wire format of a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wire {
    /// ROS 2 CDR with its encapsulation header (MCAP message encoding `cdr`).
    Cdr,
    /// ROS 1 serialisation (MCAP message encoding `ros1`, ROS 1 bags).
    Ros1,
}

impl Wire {
    /// The wire format of an MCAP message encoding, if it is a ROS one.
    pub fn from_encoding(encoding: &str) -> Option<Self> {
        match encoding {
            "cdr" => Some(Self::Cdr),
            "ros1" => Some(Self::Ros1),
            _ => None,
        }
    }
}

/// Why a message did not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// The message is shorter than its fields.
    #[error("message ends at byte {at}, {need} more byte(s) needed")]
    Truncated {
        /// Offset of the field that does not fit, bytes.
        at: usize,
        /// Bytes missing.
        need: usize,
    },
    /// The encapsulation header is not one of CDR's (big- or little-endian CDR).
    #[error("unknown CDR encapsulation {0:#06x}")]
    Encapsulation(u16),
    /// A string is not UTF-8.
    #[error("string at byte {at} is not UTF-8")]
    Utf8 {
        /// Offset of the string, bytes.
        at: usize,
    },
    /// A sequence claims more elements than the message holds.
    #[error("sequence length {len} at byte {at} exceeds the message size")]
    Length {
        /// Offset of the length, bytes.
        at: usize,
        /// The length it gives.
        len: u64,
    },
}

type DResult<T> = std::result::Result<T, DecodeError>;

/// A cursor over one serialised message.
struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    /// Where alignment is measured from (after the CDR encapsulation header).
    origin: usize,
    little: bool,
    wire: Wire,
}

impl<'a> Reader<'a> {
    fn new(buf: &'a [u8], wire: Wire) -> DResult<Self> {
        match wire {
            Wire::Ros1 => Ok(Self {
                buf,
                pos: 0,
                origin: 0,
                little: true,
                wire,
            }),
            Wire::Cdr => {
                if buf.len() < 4 {
                    return Err(DecodeError::Truncated {
                        at: 0,
                        need: 4 - buf.len(),
                    });
                }
                let id = u16::from_be_bytes([buf[0], buf[1]]);
                // 0x0000/0x0001: plain CDR BE/LE; 0x0002/0x0003: parameter list (not used by
                // these types' fixed layout, read as plain); XCDR2 0x0006..0x000b as plain CDR2
                // would need different alignment, so refuse them.
                let little = match id {
                    0x0000 | 0x0002 => false,
                    0x0001 | 0x0003 => true,
                    other => return Err(DecodeError::Encapsulation(other)),
                };
                Ok(Self {
                    buf,
                    pos: 4,
                    origin: 4,
                    little,
                    wire,
                })
            }
        }
    }

    fn align(&mut self, n: usize) {
        if self.wire == Wire::Cdr {
            let rel = self.pos - self.origin;
            let pad = (n - rel % n) % n;
            self.pos += pad;
        }
    }

    fn take(&mut self, n: usize) -> DResult<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len());
        match end {
            Some(end) => {
                let s = &self.buf[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(DecodeError::Truncated {
                at: self.pos.min(self.buf.len()),
                need: (self.pos + n).saturating_sub(self.buf.len()),
            }),
        }
    }

    fn fixed<const N: usize>(&mut self) -> DResult<[u8; N]> {
        self.align(N);
        let s = self.take(N)?;
        let mut out = [0u8; N];
        out.copy_from_slice(s);
        Ok(out)
    }

    fn u8(&mut self) -> DResult<u8> {
        Ok(self.take(1)?[0])
    }

    fn u32(&mut self) -> DResult<u32> {
        let b = self.fixed::<4>()?;
        Ok(if self.little {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }

    fn i32(&mut self) -> DResult<i32> {
        Ok(self.u32()? as i32)
    }

    fn f64(&mut self) -> DResult<f64> {
        let b = self.fixed::<8>()?;
        Ok(if self.little {
            f64::from_le_bytes(b)
        } else {
            f64::from_be_bytes(b)
        })
    }

    /// A sequence length, checked against the bytes left (each element at least `min_size`).
    fn len(&mut self, min_size: usize) -> DResult<usize> {
        let at = self.pos;
        let len = self.u32()? as usize;
        let left = self.buf.len().saturating_sub(self.pos);
        if len.saturating_mul(min_size.max(1)) > left {
            return Err(DecodeError::Length {
                at,
                len: len as u64,
            });
        }
        Ok(len)
    }

    fn string(&mut self) -> DResult<String> {
        let at = self.pos;
        let len = self.len(1)?;
        let bytes = self.take(len)?;
        // CDR counts the NUL terminator; ROS 1 has none (tolerate one anyway).
        let bytes = match bytes.split_last() {
            Some((0, rest)) => rest,
            _ => bytes,
        };
        String::from_utf8(bytes.to_vec()).map_err(|_| DecodeError::Utf8 { at })
    }

    fn bytes(&mut self) -> DResult<Vec<u8>> {
        let len = self.len(1)?;
        Ok(self.take(len)?.to_vec())
    }

    /// Where a `uint8[]` lies in the buffer, without copying it.
    fn bytes_range(&mut self) -> DResult<std::ops::Range<usize>> {
        let len = self.len(1)?;
        let start = self.pos;
        self.take(len)?;
        Ok(start..self.pos)
    }

    fn f64_seq(&mut self) -> DResult<Vec<f64>> {
        let len = self.len(8)?;
        (0..len).map(|_| self.f64()).collect()
    }

    fn f64_array<const N: usize>(&mut self) -> DResult<[f64; N]> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64()?;
        }
        Ok(out)
    }

    fn string_seq(&mut self) -> DResult<Vec<String>> {
        let len = self.len(4)?;
        (0..len).map(|_| self.string()).collect()
    }

    fn time_ns(&mut self) -> DResult<i64> {
        // ROS 2: int32 sec, uint32 nanosec; ROS 1: uint32 secs, uint32 nsecs.
        let sec = match self.wire {
            Wire::Cdr => i64::from(self.i32()?),
            Wire::Ros1 => i64::from(self.u32()?),
        };
        let nsec = i64::from(self.u32()?);
        Ok(sec * 1_000_000_000 + nsec)
    }

    fn header(&mut self) -> DResult<Header> {
        if self.wire == Wire::Ros1 {
            let _seq = self.u32()?;
        }
        let stamp_ns = self.time_ns()?;
        let frame_id = self.string()?;
        Ok(Header { stamp_ns, frame_id })
    }

    fn pose(&mut self) -> DResult<RawPose> {
        let position = self.f64_array::<3>()?;
        let orientation = self.f64_array::<4>()?;
        Ok(RawPose {
            position,
            orientation,
        })
    }

    fn transform_stamped(&mut self) -> DResult<TransformStamped> {
        let header = self.header()?;
        let child_frame_id = self.string()?;
        let transform = self.pose()?;
        Ok(TransformStamped {
            header,
            child_frame_id,
            transform,
        })
    }
}

/// Decode one message of `kind` from its serialised bytes.
pub fn decode(kind: MessageKind, wire: Wire, data: &[u8]) -> Result<Message, DecodeError> {
    decode_counted(kind, wire, data).map(|(message, _)| message)
}

/// [`decode`], and how many bytes the decoded fields took (for image kinds, whose payload ends
/// the message, anything past that is bytes a recorder appended to the standard layout).
pub fn decode_counted(
    kind: MessageKind,
    wire: Wire,
    data: &[u8],
) -> Result<(Message, usize), DecodeError> {
    let mut r = Reader::new(data, wire)?;
    let message = match kind {
        MessageKind::CompressedImage => {
            let header = r.header()?;
            let format = r.string()?;
            let data = r.bytes()?;
            Message::CompressedImage(CompressedImage {
                header,
                format,
                data: data.into(),
            })
        }
        MessageKind::Image => {
            let header = r.header()?;
            let height = r.u32()?;
            let width = r.u32()?;
            let encoding = r.string()?;
            let is_bigendian = r.u8()? != 0;
            let step = r.u32()?;
            let data = r.bytes()?;
            Message::Image(Image {
                header,
                width,
                height,
                encoding,
                is_bigendian,
                step,
                data,
            })
        }
        MessageKind::CameraInfo => {
            let header = r.header()?;
            let height = r.u32()?;
            let width = r.u32()?;
            let distortion_model = r.string()?;
            let d = r.f64_seq()?;
            let k = r.f64_array::<9>()?;
            let rect = r.f64_array::<9>()?;
            let p = r.f64_array::<12>()?;
            // binning and region of interest follow; not needed.
            Message::CameraInfo(CameraInfo {
                header,
                width,
                height,
                distortion_model,
                d,
                k,
                r: rect,
                p,
            })
        }
        MessageKind::PoseStamped => {
            let header = r.header()?;
            let pose = r.pose()?;
            Message::PoseStamped(PoseStamped { header, pose })
        }
        MessageKind::TransformStamped => Message::TransformStamped(r.transform_stamped()?),
        MessageKind::TfMessage => {
            let len = r.len(8)?;
            let transforms = (0..len)
                .map(|_| r.transform_stamped())
                .collect::<DResult<Vec<_>>>()?;
            Message::TfMessage(TfMessage { transforms })
        }
        MessageKind::JointState => {
            let header = r.header()?;
            let name = r.string_seq()?;
            let position = r.f64_seq()?;
            let velocity = r.f64_seq()?;
            let effort = r.f64_seq()?;
            Message::JointState(JointState {
                header,
                name,
                position,
                velocity,
                effort,
            })
        }
        MessageKind::String => Message::String(StdString { data: r.string()? }),
    };
    Ok((message, r.pos))
}

/// [`decode`] of a message whose bytes the caller holds: a CompressedImage's payload is a view
/// of them, not a copy.
pub fn decode_shared(kind: MessageKind, wire: Wire, data: Bytes) -> Result<Message, DecodeError> {
    if kind != MessageKind::CompressedImage {
        return decode(kind, wire, &data);
    }
    let (header, format, payload) = {
        let mut r = Reader::new(&data, wire)?;
        let header = r.header()?;
        let format = r.string()?;
        (header, format, r.bytes_range()?)
    };
    Ok(Message::CompressedImage(CompressedImage {
        header,
        format,
        data: data.slice(payload),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tiny CDR little-endian writer for the tests (alignment relative to the payload start).
    struct W {
        buf: Vec<u8>,
        ros1: bool,
    }
    impl W {
        fn cdr() -> Self {
            Self {
                buf: vec![0, 1, 0, 0],
                ros1: false,
            }
        }
        fn ros1() -> Self {
            Self {
                buf: vec![],
                ros1: true,
            }
        }
        fn align(&mut self, n: usize) {
            if !self.ros1 {
                while !(self.buf.len() - 4).is_multiple_of(n) {
                    self.buf.push(0);
                }
            }
        }
        fn u32(&mut self, v: u32) -> &mut Self {
            self.align(4);
            self.buf.extend_from_slice(&v.to_le_bytes());
            self
        }
        fn f64(&mut self, v: f64) -> &mut Self {
            self.align(8);
            self.buf.extend_from_slice(&v.to_le_bytes());
            self
        }
        fn str(&mut self, s: &str) -> &mut Self {
            if self.ros1 {
                self.u32(s.len() as u32);
                self.buf.extend_from_slice(s.as_bytes());
            } else {
                self.u32(s.len() as u32 + 1);
                self.buf.extend_from_slice(s.as_bytes());
                self.buf.push(0);
            }
            self
        }
        fn header(&mut self, sec: u32, nsec: u32, frame: &str) -> &mut Self {
            if self.ros1 {
                self.u32(9);
            }
            self.u32(sec).u32(nsec).str(frame)
        }
    }

    #[test]
    fn pose_stamped_cdr_with_alignment() {
        let mut w = W::cdr();
        // frame "ab" makes the string end unaligned, so the f64s need padding.
        w.header(3, 500, "ab");
        for v in [1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0] {
            w.f64(v);
        }
        let m = decode(MessageKind::PoseStamped, Wire::Cdr, &w.buf).unwrap();
        let Message::PoseStamped(p) = m else { panic!() };
        assert_eq!(p.header.stamp_ns, 3_000_000_500);
        assert_eq!(p.header.frame_id, "ab");
        assert_eq!(p.pose.position, [1.0, 2.0, 3.0]);
        assert_eq!(p.pose.orientation, [0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn joint_state_ros1() {
        let mut w = W::ros1();
        w.header(1, 2, "");
        w.u32(2).str("a").str("gripper");
        w.u32(2).f64(0.5).f64(0.04);
        w.u32(0).u32(0);
        let m = decode(MessageKind::JointState, Wire::Ros1, &w.buf).unwrap();
        let Message::JointState(j) = m else { panic!() };
        assert_eq!(j.header.stamp_ns, 1_000_000_002);
        assert_eq!(j.name, vec!["a", "gripper"]);
        assert_eq!(j.position, vec![0.5, 0.04]);
        assert!(j.velocity.is_empty());
    }

    #[test]
    fn bytes_past_an_image_are_counted_not_an_error() {
        // A ROS 1 CompressedImage with 4 bytes a recorder appended (the RealSense SDK does).
        let mut w = W::ros1();
        w.header(1, 2, "cam");
        w.str("jpeg");
        w.u32(3);
        w.buf.extend_from_slice(&[7, 8, 9]);
        let used = w.buf.len();
        w.buf.extend_from_slice(&[0; 4]);
        let (m, n) = decode_counted(MessageKind::CompressedImage, Wire::Ros1, &w.buf).unwrap();
        assert_eq!(n, used);
        let Message::CompressedImage(c) = m else {
            panic!()
        };
        assert_eq!(c.data, vec![7, 8, 9]);
        // decoded as a view of the message's bytes: the same message
        let owned = decode_shared(
            MessageKind::CompressedImage,
            Wire::Ros1,
            w.buf.clone().into(),
        )
        .unwrap();
        assert_eq!(owned, Message::CompressedImage(c));
        assert!(
            decode_shared(
                MessageKind::CompressedImage,
                Wire::Ros1,
                Bytes::copy_from_slice(&w.buf[..used - 1])
            )
            .is_err()
        );
    }

    #[test]
    fn truncated_message_is_an_error_not_a_panic() {
        let mut w = W::cdr();
        w.header(3, 500, "base");
        w.f64(1.0);
        for cut in 0..w.buf.len() {
            assert!(decode(MessageKind::PoseStamped, Wire::Cdr, &w.buf[..cut]).is_err());
        }
        // A huge sequence length is refused before allocating.
        let mut w = W::cdr();
        w.header(0, 0, "").str("jpeg").u32(u32::MAX);
        assert!(matches!(
            decode(MessageKind::CompressedImage, Wire::Cdr, &w.buf),
            Err(DecodeError::Length { .. })
        ));
    }

    #[test]
    fn unknown_encapsulation_refused() {
        let buf = [0u8, 7, 0, 0, 1, 2, 3, 4];
        assert_eq!(
            decode(MessageKind::String, Wire::Cdr, &buf),
            Err(DecodeError::Encapsulation(7))
        );
    }

    #[test]
    fn string_cdr() {
        let mut w = W::cdr();
        w.str("put the tomato in the red box");
        let Message::String(s) = decode(MessageKind::String, Wire::Cdr, &w.buf).unwrap() else {
            panic!()
        };
        assert_eq!(s.data, "put the tomato in the red box");
    }
}
