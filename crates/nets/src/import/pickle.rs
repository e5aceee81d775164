//! A restricted reader for the pickle inside a `torch.save` archive: it understands exactly
//! what a `state_dict` needs (dicts, tuples, lists, strings, numbers, and the three globals
//! `collections.OrderedDict`, `torch._utils._rebuild_tensor_v2` / `_rebuild_parameter` and the
//! `torch.*Storage` types of persistent ids) and refuses every other global by name. Nothing
//! is ever called or imported: this is the guarantee of PyTorch's `weights_only=True`
//! loader, by construction, and without Python.
//!
//! A hostile pickle cannot make it use unbounded memory or stack: every value is built from
//! bytes of the input except the copies the memo makes (`PUT`/`GET`), and those are counted
//! ([`MAX_MEMO_COPIES`]); nesting is bounded by [`MAX_DEPTH`] and the stack by [`MAX_STACK`].
//! Each container carries its depth and node count, so every check costs O(1) per opcode and
//! nothing recurses deeper than [`MAX_DEPTH`].

use std::collections::HashMap;

/// Deepest nesting of tuples, lists and dicts accepted (a state dict nests about 5 deep).
pub const MAX_DEPTH: usize = 64;
/// Most values (nodes of the object tree) the memo may copy over a whole pickle (`PUT` and
/// `GET`): bounds the "billion laughs" of repeated memo references. A state dict of a
/// thousand tensors needs a few tens of thousands.
pub const MAX_MEMO_COPIES: usize = 2_000_000;
/// Most entries on the pickle machine's stack at once.
pub const MAX_STACK: usize = 1_000_000;

#[derive(Debug, thiserror::Error)]
pub enum PickleError {
    #[error(
        "the pickle references {0}, which is not a tensor or dict type; refusing it without running anything (only plain tensors are accepted)"
    )]
    Global(String),
    #[error("unsupported pickle opcode 0x{0:02x} at byte {1} (not a plain state dict)")]
    Opcode(u8, usize),
    #[error("malformed pickle at byte {0}: {1}")]
    Malformed(usize, String),
    #[error(
        "pickle at byte {at}: {what} exceeds the limit of {limit} (a state dict needs far less; refusing a file that could exhaust memory)"
    )]
    Limit {
        at: usize,
        what: &'static str,
        limit: usize,
    },
}

/// A tensor as the pickle describes it: where its data lies and how it is laid out.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorRef {
    /// Name of the storage's record in the archive (`data/<key>`).
    pub key: String,
    /// The storage type, e.g. `FloatStorage`.
    pub dtype: String,
    /// Offset into the storage, in elements.
    pub offset: i64,
    pub size: Vec<i64>,
    pub stride: Vec<i64>,
}

/// How deep a value nests and how many nodes it holds.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Shape {
    depth: usize,
    nodes: usize,
}

impl Shape {
    const EMPTY: Shape = Shape { depth: 1, nodes: 1 };

    /// This container's shape once `v` is added to it.
    fn with(self, v: &V) -> Shape {
        let c = v.shape();
        Shape {
            depth: self.depth.max(c.depth + 1),
            nodes: self.nodes.saturating_add(c.nodes),
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
enum V {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Tuple(Vec<V>, Shape),
    List(Vec<V>, Shape),
    Dict(Vec<(V, V)>, Shape),
    Global(&'static str),
    Storage { key: String, dtype: String },
    Tensor(TensorRef),
    Mark,
}

impl V {
    fn shape(&self) -> Shape {
        match self {
            V::Tuple(_, s) | V::List(_, s) | V::Dict(_, s) => *s,
            _ => Shape { depth: 0, nodes: 1 },
        }
    }

    fn tuple(items: Vec<V>) -> V {
        let s = items.iter().fold(Shape::EMPTY, |s, v| s.with(v));
        V::Tuple(items, s)
    }
}

/// The globals a state dict may name; anything else is refused.
fn allowed(module: &str, name: &str) -> Result<&'static str, PickleError> {
    const STORAGES: &[&str] = &[
        "FloatStorage",
        "DoubleStorage",
        "HalfStorage",
        "BFloat16Storage",
        "LongStorage",
        "IntStorage",
        "ShortStorage",
        "CharStorage",
        "ByteStorage",
        "BoolStorage",
    ];
    match (module, name) {
        ("collections", "OrderedDict") => Ok("OrderedDict"),
        ("torch._utils", "_rebuild_tensor_v2") => Ok("_rebuild_tensor_v2"),
        ("torch._utils", "_rebuild_parameter") => Ok("_rebuild_parameter"),
        ("torch", s) if STORAGES.contains(&s) => {
            Ok(STORAGES.iter().find(|x| **x == s).copied().unwrap_or(""))
        }
        _ => Err(PickleError::Global(shown(&format!("{module}.{name}")))),
    }
}

/// A name from the file as it may be printed: control characters escaped, at most 200
/// characters.
pub fn shown(name: &str) -> String {
    let s: String = name.escape_debug().collect();
    if s.chars().count() > 200 {
        format!("{}…", s.chars().take(200).collect::<String>())
    } else {
        s
    }
}

/// Read a state dict: `(name, tensor)` in the pickle's order.
pub fn state_dict(b: &[u8]) -> Result<Vec<(String, TensorRef)>, PickleError> {
    let v = Machine::new(b).run()?;
    let V::Dict(items, _) = v else {
        return Err(PickleError::Malformed(
            b.len(),
            "the top-level object is not a dict".into(),
        ));
    };
    let mut out = Vec::new();
    for (k, v) in items {
        match (k, v) {
            (V::Str(k), V::Tensor(t)) => out.push((k, t)),
            (V::Str(k), other) => {
                return Err(PickleError::Malformed(
                    b.len(),
                    format!("entry '{}' is not a tensor but {}", shown(&k), kind(&other)),
                ));
            }
            (k, _) => {
                return Err(PickleError::Malformed(
                    b.len(),
                    format!("a key is {} instead of a string", kind(&k)),
                ));
            }
        }
    }
    Ok(out)
}

fn kind(v: &V) -> &'static str {
    match v {
        V::None => "None",
        V::Bool(_) => "a bool",
        V::Int(_) => "an int",
        V::Float(_) => "a float",
        V::Str(_) => "a string",
        V::Tuple(..) => "a tuple",
        V::List(..) => "a list",
        V::Dict(..) => "a dict",
        V::Global(_) => "a type",
        V::Storage { .. } => "a storage",
        V::Tensor(_) => "a tensor",
        V::Mark => "a mark",
    }
}

struct Machine<'a> {
    b: &'a [u8],
    pos: usize,
    stack: Vec<V>,
    memo: HashMap<u32, V>,
    /// Nodes copied through the memo so far (bounded by [`MAX_MEMO_COPIES`]).
    copied: usize,
}

impl<'a> Machine<'a> {
    fn new(b: &'a [u8]) -> Self {
        Machine {
            b,
            pos: 0,
            stack: Vec::new(),
            memo: HashMap::new(),
            copied: 0,
        }
    }

    fn bad(&self, m: impl Into<String>) -> PickleError {
        PickleError::Malformed(self.pos, m.into())
    }

    fn limit(&self, what: &'static str, limit: usize) -> PickleError {
        PickleError::Limit {
            at: self.pos,
            what,
            limit,
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], PickleError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.b.len())
            .ok_or_else(|| self.bad("truncated"))?;
        let s = &self.b[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, PickleError> {
        Ok(self.take(1)?[0])
    }

    fn u32(&mut self) -> Result<u32, PickleError> {
        let s = self.take(4)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }

    fn line(&mut self) -> Result<String, PickleError> {
        let rest = &self.b[self.pos..];
        let n = rest
            .iter()
            .position(|&c| c == b'\n')
            .ok_or_else(|| self.bad("unterminated line"))?;
        let s = String::from_utf8(rest[..n].to_vec()).map_err(|_| self.bad("non-UTF-8 name"))?;
        self.pos += n + 1;
        Ok(s)
    }

    fn text(&mut self, n: usize) -> Result<V, PickleError> {
        let s = self.take(n)?;
        Ok(V::Str(
            String::from_utf8(s.to_vec()).map_err(|_| self.bad("non-UTF-8 string"))?,
        ))
    }

    /// Push `v`, refusing a value nested deeper than [`MAX_DEPTH`] or a stack past [`MAX_STACK`].
    fn push(&mut self, v: V) -> Result<(), PickleError> {
        if v.shape().depth > MAX_DEPTH {
            return Err(self.limit("nesting depth", MAX_DEPTH));
        }
        if self.stack.len() >= MAX_STACK {
            return Err(self.limit("stack size", MAX_STACK));
        }
        self.stack.push(v);
        Ok(())
    }

    fn pop(&mut self) -> Result<V, PickleError> {
        self.stack.pop().ok_or_else(|| self.bad("stack underflow"))
    }

    fn pop_mark(&mut self) -> Result<Vec<V>, PickleError> {
        let m = self
            .stack
            .iter()
            .rposition(|v| matches!(v, V::Mark))
            .ok_or_else(|| self.bad("no mark"))?;
        let items = self.stack.split_off(m + 1);
        self.stack.pop();
        Ok(items)
    }

    fn top(&mut self) -> Result<&mut V, PickleError> {
        let pos = self.pos;
        self.stack
            .last_mut()
            .ok_or(PickleError::Malformed(pos, "stack underflow".into()))
    }

    /// Count `nodes` more copied through the memo, against [`MAX_MEMO_COPIES`].
    fn count_copy(&mut self, nodes: usize) -> Result<(), PickleError> {
        self.copied = self.copied.saturating_add(nodes);
        if self.copied > MAX_MEMO_COPIES {
            return Err(self.limit("values copied through the memo", MAX_MEMO_COPIES));
        }
        Ok(())
    }

    /// `PUT`: a copy of the top of the stack into the memo under `k`.
    fn memo_put(&mut self, k: u32) -> Result<(), PickleError> {
        let n = self.top()?.shape().nodes;
        self.count_copy(n)?;
        let v = self.top()?.clone();
        self.memo.insert(k, v);
        Ok(())
    }

    /// `GET`: a copy of the memo's entry `k` onto the stack.
    fn memo_get(&mut self, k: u32) -> Result<(), PickleError> {
        let n = match self.memo.get(&k) {
            Some(v) => v.shape().nodes,
            None => return Err(self.bad(format!("memo {k} unset"))),
        };
        self.count_copy(n)?;
        let v = self.memo[&k].clone();
        self.push(v)
    }

    /// `APPEND(S)` (`dict` false) or `SETITEM(S)` (`dict` true): add `items` to the container
    /// on top of the stack, keeping its shape within the limits.
    fn add_to_top(&mut self, items: Vec<V>, dict: bool, what: &str) -> Result<(), PickleError> {
        let pos = self.pos;
        let bad = |m: String| PickleError::Malformed(pos, m);
        let s = match (self.top()?, dict) {
            (V::List(l, s), false) => {
                for v in &items {
                    *s = s.with(v);
                }
                l.extend(items);
                *s
            }
            (V::Dict(d, s), true) => {
                if !items.len().is_multiple_of(2) {
                    return Err(bad(format!("{what} with an odd count")));
                }
                let mut it = items.into_iter();
                while let (Some(k), Some(v)) = (it.next(), it.next()) {
                    *s = s.with(&k).with(&v);
                    d.push((k, v));
                }
                *s
            }
            _ => {
                let want = if dict { "dict" } else { "list" };
                return Err(bad(format!("{what} on something that is not a {want}")));
            }
        };
        if s.depth > MAX_DEPTH {
            return Err(self.limit("nesting depth", MAX_DEPTH));
        }
        Ok(())
    }

    fn run(mut self) -> Result<V, PickleError> {
        loop {
            let at = self.pos;
            let op = self.u8()?;
            match op {
                0x80 => {
                    self.u8()?; // PROTO
                }
                0x95 => {
                    self.take(8)?; // FRAME
                }
                b'.' => return self.pop(), // STOP
                b'}' => self.push(V::Dict(vec![], Shape::EMPTY))?,
                b']' => self.push(V::List(vec![], Shape::EMPTY))?,
                b')' => self.push(V::tuple(vec![]))?,
                b'(' => self.push(V::Mark)?,
                b'N' => self.push(V::None)?,
                0x88 => self.push(V::Bool(true))?,
                0x89 => self.push(V::Bool(false))?,
                b'K' => {
                    let v = self.u8()? as i64;
                    self.push(V::Int(v))?
                }
                b'M' => {
                    let s = self.take(2)?;
                    self.push(V::Int(u16::from_le_bytes([s[0], s[1]]) as i64))?
                }
                b'J' => {
                    let v = self.u32()? as i32 as i64;
                    self.push(V::Int(v))?
                }
                0x8a => {
                    // LONG1: little-endian two's complement of n bytes.
                    let n = self.u8()? as usize;
                    let s = self.take(n)?;
                    if n > 8 {
                        return Err(self.bad("integer wider than 64 bits"));
                    }
                    let mut v: i64 = 0;
                    for (i, &c) in s.iter().enumerate() {
                        v |= (c as i64) << (8 * i);
                    }
                    if n > 0 && n < 8 && s[n - 1] & 0x80 != 0 {
                        v -= 1i64 << (8 * n);
                    }
                    self.push(V::Int(v))?
                }
                b'G' => {
                    let s = self.take(8)?;
                    let mut a = [0u8; 8];
                    a.copy_from_slice(s);
                    self.push(V::Float(f64::from_be_bytes(a)))?
                }
                b'X' | b'T' => {
                    let n = self.u32()? as usize;
                    let v = self.text(n)?;
                    self.push(v)?
                }
                0x8c | b'U' => {
                    let n = self.u8()? as usize;
                    let v = self.text(n)?;
                    self.push(v)?
                }
                b'q' => {
                    let k = self.u8()? as u32;
                    self.memo_put(k)?
                }
                b'r' => {
                    let k = self.u32()?;
                    self.memo_put(k)?
                }
                0x94 => {
                    let k = self.memo.len() as u32;
                    self.memo_put(k)?
                }
                b'h' => {
                    let k = self.u8()? as u32;
                    self.memo_get(k)?
                }
                b'j' => {
                    let k = self.u32()?;
                    self.memo_get(k)?
                }
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    self.push(V::Global(allowed(&module, &name)?))?
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    match (module, name) {
                        (V::Str(m), V::Str(n)) => self.push(V::Global(allowed(&m, &n)?))?,
                        _ => return Err(self.bad("STACK_GLOBAL without two strings")),
                    }
                }
                b't' => {
                    let items = self.pop_mark()?;
                    self.push(V::tuple(items))?
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    if self.stack.len() < n {
                        return Err(self.bad("stack underflow"));
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    self.push(V::tuple(items))?
                }
                b'a' => {
                    let v = self.pop()?;
                    self.add_to_top(vec![v], false, "APPEND")?
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    self.add_to_top(items, false, "APPENDS")?
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    self.add_to_top(vec![k, v], true, "SETITEM")?
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    self.add_to_top(items, true, "SETITEMS")?
                }
                b'Q' => {
                    let pid = self.pop()?;
                    let v = self.persistent(pid)?;
                    self.push(v)?
                }
                b'R' => {
                    let args = self.pop()?;
                    let f = self.pop()?;
                    let v = self.reduce(f, args)?;
                    self.push(v)?
                }
                b'b' => {
                    // BUILD: the state of an OrderedDict subclass (a state dict's `_metadata`)
                    // is not needed; anything else is refused.
                    let _state = self.pop()?;
                    match self.top()? {
                        V::Dict(..) => {}
                        _ => return Err(self.bad("BUILD on something other than a dict")),
                    }
                }
                _ => return Err(PickleError::Opcode(op, at)),
            }
        }
    }

    /// `('storage', torch.FloatStorage, key, location, numel)`.
    fn persistent(&self, pid: V) -> Result<V, PickleError> {
        let V::Tuple(t, _) = pid else {
            return Err(self.bad("persistent id is not a tuple"));
        };
        match t.as_slice() {
            [
                V::Str(tag),
                V::Global(dtype),
                V::Str(key),
                _location,
                V::Int(_),
            ] if tag == "storage" && dtype.ends_with("Storage") => Ok(V::Storage {
                key: key.clone(),
                dtype: dtype.to_string(),
            }),
            _ => Err(self.bad("persistent id is not a tensor storage")),
        }
    }

    fn reduce(&self, f: V, args: V) -> Result<V, PickleError> {
        let V::Tuple(a, _) = args else {
            return Err(self.bad("REDUCE arguments are not a tuple"));
        };
        let ints = |v: &V| -> Result<Vec<i64>, PickleError> {
            match v {
                V::Tuple(x, _) => x
                    .iter()
                    .map(|e| match e {
                        V::Int(i) => Ok(*i),
                        _ => Err(self.bad("a size or stride is not an int")),
                    })
                    .collect(),
                _ => Err(self.bad("a size or stride is not a tuple")),
            }
        };
        match f {
            V::Global("OrderedDict") if a.is_empty() => Ok(V::Dict(vec![], Shape::EMPTY)),
            V::Global("_rebuild_tensor_v2") if a.len() >= 4 => {
                let (V::Storage { key, dtype }, V::Int(offset)) = (&a[0], &a[1]) else {
                    return Err(self.bad("_rebuild_tensor_v2 without a storage and offset"));
                };
                Ok(V::Tensor(TensorRef {
                    key: key.clone(),
                    dtype: dtype.clone(),
                    offset: *offset,
                    size: ints(&a[2])?,
                    stride: ints(&a[3])?,
                }))
            }
            V::Global("_rebuild_parameter") if !a.is_empty() => match &a[0] {
                t @ V::Tensor(_) => Ok(t.clone()),
                _ => Err(self.bad("_rebuild_parameter of a non-tensor")),
            },
            V::Global(g) => Err(self.bad(format!("{g} called with unexpected arguments"))),
            _ => Err(self.bad("REDUCE of something that is not an allowed type")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What `torch.save({'w': torch.zeros(2, 3)})` pickles (protocol 2), by hand.
    fn one_tensor() -> Vec<u8> {
        let mut b = vec![0x80, 2];
        b.extend(b"ccollections\nOrderedDict\nq\x00)Rq\x01(");
        b.extend(b"X\x01\x00\x00\x00w");
        b.extend(b"ctorch._utils\n_rebuild_tensor_v2\nq\x02(");
        b.extend(b"(X\x07\x00\x00\x00storagectorch\nFloatStorage\nX\x01\x00\x00\x000X\x03\x00\x00\x00cpuK\x06tQ");
        b.extend(b"K\x00K\x02K\x03\x86K\x03K\x01\x86\x89ccollections\nOrderedDict\n)RtR");
        b.extend(b"u}bq\x03.");
        b
    }

    #[test]
    fn reads_a_state_dict_by_hand() {
        let sd = state_dict(&one_tensor()).unwrap();
        assert_eq!(sd.len(), 1);
        assert_eq!(sd[0].0, "w");
        assert_eq!(
            sd[0].1,
            TensorRef {
                key: "0".into(),
                dtype: "FloatStorage".into(),
                offset: 0,
                size: vec![2, 3],
                stride: vec![3, 1],
            }
        );
    }

    #[test]
    fn refuses_any_other_global_without_calling_it() {
        // pickle.dumps of os.system('echo pwned'), protocol 2.
        let evil = b"\x80\x02cposix\nsystem\nq\x00X\x0a\x00\x00\x00echo pwnedq\x01\x85q\x02Rq\x03.";
        let e = state_dict(evil).unwrap_err().to_string();
        assert!(e.contains("posix.system") && e.contains("refusing"), "{e}");
        let e = state_dict(b"\x80\x02cbuiltins\neval\n.")
            .unwrap_err()
            .to_string();
        assert!(e.contains("builtins.eval"), "{e}");
    }

    #[test]
    fn truncated_input_is_an_error_not_a_panic() {
        let b = one_tensor();
        for n in 0..b.len() {
            assert!(state_dict(&b[..n]).is_err());
        }
    }
}
