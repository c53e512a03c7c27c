//! TCPROS framing: connection headers and length-prefixed messages.

use std::collections::HashMap;
use std::io;

use tokio::io::{AsyncRead, AsyncReadExt};

/// Largest message accepted by default; a longer length prefix means a broken peer.
pub const MAX_MESSAGE: usize = 16 << 20;
/// Largest connection header accepted: the longest `message_definition` of common ROS
/// types is a few tens of kilobytes.
pub const MAX_HEADER: usize = 256 << 10;
/// A frame's buffer grows by at most this much before the bytes to fill it have arrived,
/// so a length prefix alone (a lie, or a peer that stalls) cannot make it allocate.
pub const READ_CHUNK: usize = 64 << 10;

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

/// Reads one length-prefixed frame of at most `max` bytes into `buf` (reused between
/// calls). The buffer grows only as the bytes arrive, [`READ_CHUNK`] at a time.
pub async fn read_frame<R: AsyncRead + Unpin>(r: &mut R, buf: &mut Vec<u8>, max: usize) -> io::Result<()> {
    let mut len = [0u8; 4];
    r.read_exact(&mut len).await?;
    let n = u32::from_le_bytes(len) as usize;
    if n > max {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("frame of {n} bytes, more than {max}"),
        ));
    }
    buf.clear();
    while buf.len() < n {
        let have = buf.len();
        let want = (n - have).min(READ_CHUNK);
        buf.resize(have + want, 0);
        r.read_exact(&mut buf[have..]).await?;
    }
    Ok(())
}

/// Reads a connection header of at most [`MAX_HEADER`] bytes.
pub async fn read_header<R: AsyncRead + Unpin>(r: &mut R) -> io::Result<HashMap<String, String>> {
    let mut buf = Vec::new();
    read_frame(r, &mut buf, MAX_HEADER).await?;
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

    #[tokio::test]
    async fn a_length_prefix_alone_allocates_nothing_and_a_huge_one_is_refused() {
        // 2 GB claimed: refused before any allocation.
        let mut buf = Vec::new();
        let mut r: &[u8] = &[0, 0, 0, 0x80, 1, 2, 3];
        let e = read_frame(&mut r, &mut buf, MAX_MESSAGE).await.unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidData);
        assert!(e.to_string().contains("2147483648 bytes"), "{e}");
        assert_eq!(buf.capacity(), 0);
        // 16 MB claimed, 3 bytes sent: the buffer never grew past one chunk.
        let mut r: &[u8] = &[0, 0, 0, 1, 1, 2, 3];
        let e = read_frame(&mut r, &mut buf, MAX_MESSAGE).await.unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::UnexpectedEof);
        assert!(buf.capacity() <= 2 * READ_CHUNK, "{}", buf.capacity());
        // A 1 MB connection header is refused.
        let mut big = (1u32 << 20).to_le_bytes().to_vec();
        big.extend(std::iter::repeat_n(b'a', 1 << 20));
        let e = read_header(&mut big.as_slice()).await.unwrap_err();
        assert!(e.to_string().contains("more than 262144"), "{e}");
        // A frame longer than one chunk arrives whole.
        let body: Vec<u8> = (0..200_000u32).map(|i| i as u8).collect();
        let framed = frame(&body);
        read_frame(&mut framed.as_slice(), &mut buf, MAX_MESSAGE)
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(buf, body);
    }
}
