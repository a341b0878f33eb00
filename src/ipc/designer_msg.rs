//! The designer's request/reply messages (CLI ↔ designer), over publish-subscribe with request
//! ids: `…/designer_requests` (history 1, so a designer restarted mid-job sees the request it
//! was serving again) and `…/designer_replies` (progress, then one final reply per request).
//! The body is JSON text of bounded size ([`BODY_BYTES`]), checked before it is parsed.
//!
//! Why not iceoryx2 request-response: a request must outlive the designer that took it (kill
//! -9, restart, carry on), and a client must see the restarted designer's replies; with
//! request ids on two pub-sub services neither side holds a connection that a kill breaks.

use super::payload::LAYOUT_VERSION;
use iceoryx2::prelude::*;

/// Largest JSON body of a request or reply [bytes].
pub const BODY_BYTES: usize = 4096;

/// Why a message body could not be read or written.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BodyError {
    /// Longer than [`BODY_BYTES`].
    #[error("body of {0} bytes is over {BODY_BYTES}")]
    TooLong(usize),
    /// The length field is out of range.
    #[error("length field {0} is over {BODY_BYTES}")]
    BadLength(u32),
    /// Not UTF-8.
    #[error("body is not UTF-8")]
    NotUtf8,
    /// Another layout.
    #[error("layout {0}, expected {LAYOUT_VERSION}")]
    Layout(u32),
}

fn put(buf: &mut [u8; BODY_BYTES], len: &mut u32, text: &str) -> Result<(), BodyError> {
    let b = text.as_bytes();
    if b.len() > BODY_BYTES {
        return Err(BodyError::TooLong(b.len()));
    }
    buf[..b.len()].copy_from_slice(b);
    buf[b.len()..].fill(0);
    *len = b.len() as u32;
    Ok(())
}

fn get(layout: u32, buf: &[u8; BODY_BYTES], len: u32) -> Result<&str, BodyError> {
    if layout != LAYOUT_VERSION {
        return Err(BodyError::Layout(layout));
    }
    let n = len as usize;
    if n > BODY_BYTES {
        return Err(BodyError::BadLength(len));
    }
    std::str::from_utf8(&buf[..n]).map_err(|_| BodyError::NotUtf8)
}

/// A request to the designer, CLI → designer.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("modalrt::DesignerRequest_v1")]
#[repr(C)]
pub struct DesignerRequest {
    /// [`LAYOUT_VERSION`].
    pub layout: u32,
    /// Bytes of `body` in use.
    pub len: u32,
    /// Request id, unique and increasing (the CLI uses the wall clock in ns).
    pub id: u64,
    /// JSON text.
    pub body: [u8; BODY_BYTES],
}

impl DesignerRequest {
    /// Request `id` with body `json`.
    pub fn new(id: u64, json: &str) -> Result<Self, BodyError> {
        let mut r = DesignerRequest {
            layout: LAYOUT_VERSION,
            len: 0,
            id,
            body: [0; BODY_BYTES],
        };
        put(&mut r.body, &mut r.len, json)?;
        Ok(r)
    }

    /// The JSON text, checked.
    pub fn text(&self) -> Result<&str, BodyError> {
        get(self.layout, &self.body, self.len)
    }
}

/// A reply, designer → CLI.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("modalrt::DesignerReply_v1")]
#[repr(C)]
pub struct DesignerReply {
    /// [`LAYOUT_VERSION`].
    pub layout: u32,
    /// [`DesignerReply::PROGRESS`], [`DesignerReply::DONE`] or [`DesignerReply::FAILED`].
    pub state: u32,
    /// The request answered.
    pub request: u64,
    /// Progress: work done of `total` (e.g. samples recorded).
    pub done: u64,
    /// Progress: work in all.
    pub total: u64,
    /// Bytes of `body` in use.
    pub len: u32,
    /// Reserved.
    pub reserved: u32,
    /// JSON text (DONE: the result; FAILED: `{"error": …}`; PROGRESS: `{"phase": …}`).
    pub body: [u8; BODY_BYTES],
}

impl DesignerReply {
    /// Still working.
    pub const PROGRESS: u32 = 1;
    /// Finished: the body is the result.
    pub const DONE: u32 = 2;
    /// Failed or refused: the body says why.
    pub const FAILED: u32 = 3;

    /// A reply to `request`.
    pub fn new(request: u64, state: u32, json: &str) -> Result<Self, BodyError> {
        let mut r = DesignerReply {
            layout: LAYOUT_VERSION,
            state,
            request,
            done: 0,
            total: 0,
            len: 0,
            reserved: 0,
            body: [0; BODY_BYTES],
        };
        put(&mut r.body, &mut r.len, json)?;
        Ok(r)
    }

    /// The JSON text, checked.
    pub fn text(&self) -> Result<&str, BodyError> {
        get(self.layout, &self.body, self.len)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bodies_round_trip_and_bad_ones_are_refused() {
        let r = DesignerRequest::new(7, r#"{"op":"status"}"#).unwrap();
        assert_eq!(r.text().unwrap(), r#"{"op":"status"}"#);
        assert_eq!(
            DesignerRequest::new(1, &"x".repeat(BODY_BYTES + 1)).unwrap_err(),
            BodyError::TooLong(BODY_BYTES + 1)
        );
        let mut bad = r;
        bad.len = BODY_BYTES as u32 + 1;
        assert_eq!(bad.text().unwrap_err(), BodyError::BadLength(bad.len));
        bad.len = 2;
        bad.body[0] = 0xff;
        assert_eq!(bad.text().unwrap_err(), BodyError::NotUtf8);
        bad.layout = 9;
        assert_eq!(bad.text().unwrap_err(), BodyError::Layout(9));
        let rep = DesignerReply::new(7, DesignerReply::DONE, "{}").unwrap();
        assert_eq!((rep.request, rep.text().unwrap()), (7, "{}"));
    }
}
