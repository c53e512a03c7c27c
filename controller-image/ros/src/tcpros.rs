//! TCPROS framing: connection headers and length-prefixed messages.

use std::collections::HashMap;
use std::io;

use tokio::io::{AsyncRead, AsyncReadExt};

/// Largest message or header accepted; a longer length prefix means a broken peer.
pub const MAX_FRAME: usize = 64 << 20;

/// Encodes a connection header.
pub fn encode_header(fields: &[(&str, &str)]) -> Vec<u8> {
    let mut body = Vec::new();
    for (k, v) in fields {
        let field = format!("{k}={v}");
        body.extend_from_slice(&(field.len() as u32).to_le_bytes());
        body.extend_from_slice(field.as_bytes());
    }
    let mut out = (body.len() as u32).to_le_bytes().to_vec();
    out.extend_from_slice(&body);
    out
}

/// Decodes the body of a connection header (without its length prefix).
pub fn decode_header(body: &[u8]) -> io::Result<HashMap<String, String>> {
    let bad = |m: &str| io::Error::new(io::ErrorKind::InvalidData, m.to_owned());
    let mut fields = HashMap::new();
    let mut rest = body;
    while !rest.is_empty() {
        if rest.len() < 4 {
            return Err(bad("truncated header field length"));
        }
        let n = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize;
        rest = &rest[4..];
        if n > rest.len() {
            return Err(bad("header field longer than the header"));
        }
        let field = std::str::from_utf8(&rest[..n]).map_err(|_| bad("header field is not UTF-8"))?;
        let (k, v) = field.split_once('=').ok_or_else(|| bad("header field without '='"))?;
        fields.insert(k.to_owned(), v.to_owned());
        rest = &rest[n..];
    }
    Ok(fields)
}

/// Reads one length-prefixed frame into `buf` (reused between calls).
pub async fn read_frame<R: AsyncRead + Unpin>(r: &mut R, buf: &mut Vec<u8>) -> io::Result<()> {
    let mut len = [0u8; 4];
    r.read_exact(&mut len).await?;
    let n = u32::from_le_bytes(len) as usize;
    if n > MAX_FRAME {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("frame of {n} bytes"),
        ));
    }
    buf.resize(n, 0);
    r.read_exact(buf).await?;
    Ok(())
}

/// Reads a connection header.
pub async fn read_header<R: AsyncRead + Unpin>(r: &mut R) -> io::Result<HashMap<String, String>> {
    let mut buf = Vec::new();
    read_frame(r, &mut buf).await?;
    decode_header(&buf)
}

/// Prefixes a serialised message with its length.
pub fn frame(msg: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(msg.len() + 4);
    out.extend_from_slice(&(msg.len() as u32).to_le_bytes());
    out.extend_from_slice(msg);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_round_trips_and_rejects_garbage() {
        let h = encode_header(&[("topic", "/a"), ("tcp_nodelay", "1"), ("message_definition", "x=y\nz")]);
        let fields = decode_header(&h[4..]).unwrap_or_default();
        assert_eq!(fields.get("tcp_nodelay").map(String::as_str), Some("1"));
        assert_eq!(fields.get("message_definition").map(String::as_str), Some("x=y\nz"));
        assert!(decode_header(&[9, 0, 0, 0, b'a']).is_err());
        assert!(decode_header(&[1, 0, 0, 0, b'a']).is_err());
    }
}
