//! A small XML-RPC implementation: what the ROS master and slave APIs use.

use std::fmt::Write as _;
use std::time::Duration;

use crate::http::{self, HttpError};

/// An XML-RPC value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Int(i32),
    Bool(bool),
    Str(String),
    Double(f64),
    Array(Vec<Value>),
    Struct(Vec<(String, Value)>),
}

impl Value {
    pub fn as_int(&self) -> Option<i32> {
        match self {
            Value::Int(i) => Some(*i),
            _ => None,
        }
    }
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }
    pub fn as_array(&self) -> Option<&[Value]> {
        match self {
            Value::Array(a) => Some(a),
            _ => None,
        }
    }
}

impl From<&str> for Value {
    fn from(s: &str) -> Self {
        Value::Str(s.to_owned())
    }
}
impl From<String> for Value {
    fn from(s: String) -> Self {
        Value::Str(s)
    }
}
impl From<i32> for Value {
    fn from(i: i32) -> Self {
        Value::Int(i)
    }
}

/// What went wrong in an XML-RPC exchange.
#[derive(Debug, thiserror::Error)]
pub enum RpcError {
    #[error(transparent)]
    Http(#[from] HttpError),
    #[error("{uri} answered HTTP {status}: {body}")]
    Status { uri: String, status: u16, body: String },
    #[error("malformed XML-RPC: {0}")]
    Malformed(String),
    #[error("XML-RPC fault: {0}")]
    Fault(String),
    #[error("bad URI {0}")]
    BadUri(String),
    #[error("ROS API error from {method}: {message}")]
    Ros { method: String, message: String },
}

fn escape(s: &str, out: &mut String) {
    for c in s.chars() {
        match c {
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '&' => out.push_str("&amp;"),
            c => out.push(c),
        }
    }
}

fn unescape(s: &str) -> String {
    if !s.contains('&') {
        return s.to_owned();
    }
    let mut out = String::with_capacity(s.len());
    let mut rest = s;
    while let Some(i) = rest.find('&') {
        out.push_str(&rest[..i]);
        rest = &rest[i..];
        // a `&` that no `;` follows is text (the rest is pushed as it is)
        let Some(end) = rest.find(';') else {
            break;
        };
        let entity = &rest[1..end];
        let decoded = match entity {
            "lt" => Some('<'),
            "gt" => Some('>'),
            "amp" => Some('&'),
            "quot" => Some('"'),
            "apos" => Some('\''),
            e if e.starts_with("#x") => u32::from_str_radix(&e[2..], 16).ok().and_then(char::from_u32),
            e if e.starts_with('#') => e[1..].parse().ok().and_then(char::from_u32),
            _ => None,
        };
        match decoded {
            Some(c) => {
                out.push(c);
                rest = &rest[end + 1..];
            }
            None => {
                out.push('&');
                rest = &rest[1..];
            }
        }
    }
    out.push_str(rest);
    out
}

fn write_value(v: &Value, out: &mut String) {
    out.push_str("<value>");
    match v {
        Value::Int(i) => {
            let _ = write!(out, "<i4>{i}</i4>");
        }
        Value::Bool(b) => {
            let _ = write!(out, "<boolean>{}</boolean>", u8::from(*b));
        }
        Value::Str(s) => {
            out.push_str("<string>");
            escape(s, out);
            out.push_str("</string>");
        }
        Value::Double(d) => {
            let _ = write!(out, "<double>{d}</double>");
        }
        Value::Array(a) => {
            out.push_str("<array><data>");
            a.iter().for_each(|v| write_value(v, out));
            out.push_str("</data></array>");
        }
        Value::Struct(members) => {
            out.push_str("<struct>");
            for (k, v) in members {
                out.push_str("<member><name>");
                escape(k, out);
                out.push_str("</name>");
                write_value(v, out);
                out.push_str("</member>");
            }
            out.push_str("</struct>");
        }
    }
    out.push_str("</value>");
}

/// Serialises a method call.
pub fn method_call(method: &str, params: &[Value]) -> String {
    let mut out = String::from("<?xml version=\"1.0\"?><methodCall><methodName>");
    escape(method, &mut out);
    out.push_str("</methodName><params>");
    for p in params {
        out.push_str("<param>");
        write_value(p, &mut out);
        out.push_str("</param>");
    }
    out.push_str("</params></methodCall>");
    out
}

/// Serialises a successful response.
pub fn method_response(value: &Value) -> String {
    let mut out = String::from("<?xml version=\"1.0\"?><methodResponse><params><param>");
    write_value(value, &mut out);
    out.push_str("</param></params></methodResponse>");
    out
}

/// Serialises a fault.
pub fn fault_response(message: &str) -> String {
    let mut out = String::from("<?xml version=\"1.0\"?><methodResponse><fault>");
    write_value(
        &Value::Struct(vec![
            ("faultCode".into(), Value::Int(1)),
            ("faultString".into(), message.into()),
        ]),
        &mut out,
    );
    out.push_str("</fault></methodResponse>");
    out
}

/// How deep arrays and structs may nest: ROS' answers go three levels deep
/// (`getSystemState`); a deeper one is garbage, and must not exhaust the stack.
pub const MAX_DEPTH: usize = 32;

struct Parser<'a> {
    s: &'a str,
    pos: usize,
    depth: usize,
}

#[derive(Debug, PartialEq)]
enum Tag<'a> {
    Open(&'a str),
    Close(&'a str),
    Empty(&'a str),
}

impl<'a> Parser<'a> {
    fn err<T>(&self, what: &str) -> Result<T, RpcError> {
        let near: String = self.s[self.pos..].chars().take(40).collect();
        Err(RpcError::Malformed(format!("{what} near `{near}`")))
    }

    fn skip_ws(&mut self) {
        let rest = &self.s[self.pos..];
        self.pos += rest.len() - rest.trim_start().len();
    }

    /// Skips whitespace, the XML declaration and comments, then reads a tag.
    fn tag(&mut self) -> Result<Tag<'a>, RpcError> {
        loop {
            self.skip_ws();
            let rest = &self.s[self.pos..];
            if rest.starts_with("<?") || rest.starts_with("<!--") {
                let close = if rest.starts_with("<?") { "?>" } else { "-->" };
                match rest.find(close) {
                    Some(i) => self.pos += i + close.len(),
                    None => return self.err("unterminated declaration"),
                }
                continue;
            }
            if !rest.starts_with('<') {
                return self.err("expected a tag");
            }
            let Some(end) = rest.find('>') else {
                return self.err("unterminated tag");
            };
            let inner = &rest[1..end];
            self.pos += end + 1;
            let name_of = |s: &'a str| s.split_whitespace().next().unwrap_or("");
            return Ok(if let Some(n) = inner.strip_prefix('/') {
                Tag::Close(n.trim())
            } else if let Some(n) = inner.strip_suffix('/') {
                Tag::Empty(name_of(n))
            } else {
                Tag::Open(name_of(inner))
            });
        }
    }

    fn expect(&mut self, want: Tag<'_>) -> Result<(), RpcError> {
        let got = self.tag()?;
        if got != want {
            return self.err(&format!("expected {want:?}, got {got:?}"));
        }
        Ok(())
    }

    fn text(&mut self) -> String {
        let rest = &self.s[self.pos..];
        let end = rest.find('<').unwrap_or(rest.len());
        self.pos += end;
        unescape(&rest[..end])
    }

    /// Parses what follows an opening `<value>`, including the closing tag.
    fn value_body(&mut self) -> Result<Value, RpcError> {
        if self.depth >= MAX_DEPTH {
            return self.err(&format!("values nested deeper than {MAX_DEPTH}"));
        }
        self.depth += 1;
        let v = self.value_inner();
        self.depth -= 1;
        v
    }

    fn value_inner(&mut self) -> Result<Value, RpcError> {
        let start = self.pos;
        self.skip_ws();
        if !self.s[self.pos..].starts_with('<') || self.s[self.pos..].starts_with("</value>") {
            // An untyped value is a string.
            self.pos = start;
            let text = self.text();
            self.expect(Tag::Close("value"))?;
            return Ok(Value::Str(text));
        }
        let v = match self.tag()? {
            Tag::Empty("string") => Value::Str(String::new()),
            Tag::Empty("nil") => Value::Str(String::new()),
            Tag::Empty("array") => Value::Array(vec![]),
            Tag::Open(t @ ("string" | "i4" | "int" | "boolean" | "double")) => {
                let text = self.text();
                self.expect(Tag::Close(t))?;
                match t {
                    "string" => Value::Str(text),
                    "boolean" => Value::Bool(text.trim() == "1"),
                    "double" => Value::Double(
                        text.trim()
                            .parse()
                            .map_err(|_| RpcError::Malformed(format!("double {text}")))?,
                    ),
                    _ => Value::Int(
                        text.trim()
                            .parse()
                            .map_err(|_| RpcError::Malformed(format!("int {text}")))?,
                    ),
                }
            }
            Tag::Open("array") => {
                let mut items = vec![];
                match self.tag()? {
                    Tag::Empty("data") => {}
                    Tag::Open("data") => loop {
                        match self.tag()? {
                            Tag::Open("value") => items.push(self.value_body()?),
                            Tag::Close("data") => break,
                            _ => return self.err("expected a value in an array"),
                        }
                    },
                    _ => return self.err("expected <data>"),
                }
                self.expect(Tag::Close("array"))?;
                Value::Array(items)
            }
            Tag::Open("struct") => {
                let mut members = vec![];
                loop {
                    match self.tag()? {
                        Tag::Open("member") => {
                            self.expect(Tag::Open("name"))?;
                            let name = self.text();
                            self.expect(Tag::Close("name"))?;
                            self.expect(Tag::Open("value"))?;
                            members.push((name, self.value_body()?));
                            self.expect(Tag::Close("member"))?;
                        }
                        Tag::Close("struct") => break,
                        _ => return self.err("expected a member"),
                    }
                }
                Value::Struct(members)
            }
            _ => return self.err("unsupported value type"),
        };
        self.expect(Tag::Close("value"))?;
        Ok(v)
    }

    fn params(&mut self) -> Result<Vec<Value>, RpcError> {
        let mut out = vec![];
        match self.tag()? {
            Tag::Empty("params") => return Ok(out),
            Tag::Open("params") => {}
            _ => return self.err("expected <params>"),
        }
        loop {
            match self.tag()? {
                Tag::Open("param") => {
                    self.expect(Tag::Open("value"))?;
                    out.push(self.value_body()?);
                    self.expect(Tag::Close("param"))?;
                }
                Tag::Close("params") => return Ok(out),
                _ => return self.err("expected <param>"),
            }
        }
    }
}

/// Parses a method call into its name and parameters.
pub fn parse_call(xml: &str) -> Result<(String, Vec<Value>), RpcError> {
    let mut p = Parser {
        s: xml,
        pos: 0,
        depth: 0,
    };
    p.expect(Tag::Open("methodCall"))?;
    p.expect(Tag::Open("methodName"))?;
    let name = p.text().trim().to_owned();
    p.expect(Tag::Close("methodName"))?;
    let params = p.params()?;
    Ok((name, params))
}

/// Parses a method response into its value, or the fault's message.
pub fn parse_response(xml: &str) -> Result<Value, RpcError> {
    let mut p = Parser {
        s: xml,
        pos: 0,
        depth: 0,
    };
    p.expect(Tag::Open("methodResponse"))?;
    let start = p.pos;
    if p.tag()? == Tag::Open("fault") {
        p.expect(Tag::Open("value"))?;
        let v = p.value_body()?;
        let msg = match &v {
            Value::Struct(m) => m
                .iter()
                .find(|(k, _)| k == "faultString")
                .map(|(_, v)| format!("{v:?}"))
                .unwrap_or_default(),
            other => format!("{other:?}"),
        };
        return Err(RpcError::Fault(msg));
    }
    p.pos = start;
    p.params()?
        .into_iter()
        .next()
        .ok_or_else(|| RpcError::Malformed("response without a value".into()))
}

/// Calls `method` on the XML-RPC server at `uri` (its own path; one connection per call).
/// An HTTP status other than 200 is an error with the start of the body.
pub async fn call(uri: &str, method: &str, params: &[Value], timeout: Duration) -> Result<Value, RpcError> {
    let body = method_call(method, params).into_bytes();
    let answer = http::post(uri, "text/xml", body, timeout, http::MAX_RESPONSE).await?;
    let text = String::from_utf8_lossy(&answer.body);
    if answer.status != 200 {
        return Err(RpcError::Status {
            uri: uri.into(),
            status: answer.status,
            body: text.chars().take(200).collect(),
        });
    }
    parse_response(&text)
}

/// Calls a ROS API method and unpacks its `[code, statusMessage, value]` answer.
pub async fn ros_call(uri: &str, method: &str, params: &[Value], timeout: Duration) -> Result<Value, RpcError> {
    let v = call(uri, method, params, timeout).await?;
    let Value::Array(mut parts) = v else {
        return Err(RpcError::Malformed(format!("{method} answered {v:?}")));
    };
    if parts.len() != 3 {
        return Err(RpcError::Malformed(format!("{method} answered {} items", parts.len())));
    }
    let value = parts.pop().unwrap_or(Value::Int(0));
    let message = parts
        .pop()
        .and_then(|m| m.as_str().map(str::to_owned))
        .unwrap_or_default();
    match parts[0].as_int() {
        Some(1) => Ok(value),
        _ => Err(RpcError::Ros {
            method: method.into(),
            message,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn call_round_trips() {
        let params = vec![
            Value::from("/node"),
            Value::Array(vec![Value::Int(1), Value::from("a<b&c")]),
            Value::Bool(true),
        ];
        let xml = method_call("registerSubscriber", &params);
        let (name, parsed) = parse_call(&xml).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(name, "registerSubscriber");
        assert_eq!(parsed, params);
    }

    #[test]
    fn parses_python_style_responses() {
        // As Python's xmlrpc.client formats them: newlines between elements, untyped strings.
        let xml = "<?xml version='1.0'?>\n<methodResponse>\n<params>\n<param>\n<value><array><data>\n<value><int>1</int></value>\n\
                   <value><string>Subscribed to [/a]</string></value>\n<value><array><data>\n<value>http://h:1/</value>\n</data></array></value>\n\
                   </data></array></value>\n</param>\n</params>\n</methodResponse>\n";
        let v = parse_response(xml).unwrap_or_else(|e| panic!("{e}"));
        let a = v.as_array().unwrap_or_default();
        assert_eq!(a[0], Value::Int(1));
        assert_eq!(a[2], Value::Array(vec![Value::from("http://h:1/")]));
    }

    #[test]
    fn faults_and_garbage_are_errors() {
        assert!(matches!(parse_response(&fault_response("nope")), Err(RpcError::Fault(m)) if m.contains("nope")));
        assert!(parse_response("<methodResponse><params><param><value><int>x</int>").is_err());
        assert!(parse_call("not xml").is_err());
        assert!(parse_call("<methodCall><methodName>a</methodName><params><param><value><struct><member>").is_err());
    }

    #[test]
    fn deep_nesting_is_refused_without_recursing_further() {
        let deep = |n: usize| {
            format!(
                "<methodResponse><params><param><value>{}<int>1</int>{}</value></param></params></methodResponse>",
                "<array><data><value>".repeat(n),
                "</value></data></array>".repeat(n)
            )
        };
        assert!(parse_response(&deep(MAX_DEPTH - 1)).is_ok());
        let err = parse_response(&deep(100_000)).map(|_| ()).unwrap_err().to_string();
        assert!(err.contains("nested deeper than 32"), "{err}");
    }

    #[test]
    fn entities_decode() {
        assert_eq!(unescape("a&lt;b&amp;&#65;&#x42;&bogus"), "a<b&AB&bogus");
        // a `&` at the end, or with no `;` after it, is text (the fuzz test found the first
        // one panicking)
        assert_eq!(unescape("a&"), "a&");
        assert_eq!(unescape("&"), "&");
        assert_eq!(unescape("x&lt;y&z"), "x<y&z");
        assert_eq!(unescape("&&lt;"), "&<");
    }
}
