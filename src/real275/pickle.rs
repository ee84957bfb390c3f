//! A focused reader for the Python pickles that hold REAL275 ground truth.
//!
//! The `*_label.pkl` files are dicts of numpy arrays, lists and strings written by
//! Python 3 with pickle protocols 2, 3 or 4 and by numpy 1.x or 2.x. This reader
//! implements exactly that subset — the container and scalar opcodes, the memo, and
//! the four numpy globals (`_reconstruct`, `ndarray`, `dtype`, `scalar`, under both
//! `numpy.core` and `numpy._core`) plus the two ways protocol 2 spells byte strings,
//! `_codecs.encode(str, "latin1")` and `bytes()` — and rejects everything
//! else with the offending opcode or global named. General-purpose pickle crates were
//! not used because none of them rebuilds numpy arrays: serde-pickle turns unknown
//! globals into opaque placeholders (so an array silently disappears) and candle's
//! reader targets PyTorch checkpoints and lacks protocol-4 opcodes and numpy.

use std::cell::RefCell;
use std::collections::HashMap;
use std::rc::Rc;

/// Why a pickle could not be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PickleError {
    /// The stream ended inside an opcode or before STOP.
    #[error("truncated pickle at byte {0}")]
    Truncated(usize),
    /// An opcode outside the supported subset.
    #[error("unsupported pickle opcode 0x{code:02x} ({name}) at byte {offset}")]
    UnsupportedOpcode {
        /// The opcode byte.
        code: u8,
        /// Its name in Python's `pickletools`, or `unknown`.
        name: &'static str,
        /// Where it starts.
        offset: usize,
    },
    /// A global (class or function) outside the supported subset.
    #[error("unsupported pickle global {module}.{name} at byte {offset}")]
    UnsupportedGlobal {
        /// Its module.
        module: String,
        /// Its qualified name.
        name: String,
        /// Where the opcode that named it starts.
        offset: usize,
    },
    /// A well-formed opcode applied to something it cannot act on.
    #[error("malformed pickle at byte {offset}: {reason}")]
    Malformed {
        /// Where the opcode starts.
        offset: usize,
        /// What was wrong.
        reason: String,
    },
    /// A numpy dtype outside the numeric, boolean and unicode kinds.
    #[error("unsupported numpy dtype {0:?}")]
    UnsupportedDtype(String),
}

/// A decoded Python value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// `None`.
    None,
    /// `bool` (and numpy booleans).
    Bool(bool),
    /// `int` (and numpy integer scalars) that fit an i64.
    Int(i64),
    /// `float` (and numpy float scalars).
    Float(f64),
    /// `str` (and `numpy.str_`).
    Str(String),
    /// `bytes`, or a Python 2 `str` read as bytes.
    Bytes(Vec<u8>),
    /// `list`.
    List(Vec<Value>),
    /// `tuple`.
    Tuple(Vec<Value>),
    /// `dict`, in insertion order.
    Dict(Vec<(Value, Value)>),
    /// `numpy.ndarray`, in C (row-major) order.
    Array(NdArray),
}

impl Value {
    /// A short name of the value's kind, for error messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Value::None => "None",
            Value::Bool(_) => "bool",
            Value::Int(_) => "int",
            Value::Float(_) => "float",
            Value::Str(_) => "str",
            Value::Bytes(_) => "bytes",
            Value::List(_) => "list",
            Value::Tuple(_) => "tuple",
            Value::Dict(_) => "dict",
            Value::Array(_) => "ndarray",
        }
    }

    /// The entry of a dict whose key is the string `key` (a `str`, or ASCII `bytes`
    /// as Python 2 wrote them).
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Value::Dict(items) => items.iter().find_map(|(k, v)| match k {
                Value::Str(s) if s == key => Some(v),
                Value::Bytes(b) if b.as_slice() == key.as_bytes() => Some(v),
                _ => None,
            }),
            _ => None,
        }
    }
}

/// A numpy array's elements, by kind.
#[derive(Debug, Clone, PartialEq)]
pub enum ArrayData {
    /// Floating-point dtypes (`f2` is not supported; `f4` widens exactly).
    Float(Vec<f64>),
    /// Signed and unsigned integer dtypes (`u8` values above i64::MAX are rejected).
    Int(Vec<i64>),
    /// `b1`.
    Bool(Vec<bool>),
    /// Fixed-width unicode `U<n>`, trailing NULs stripped.
    Str(Vec<String>),
}

impl ArrayData {
    fn len(&self) -> usize {
        match self {
            ArrayData::Float(v) => v.len(),
            ArrayData::Int(v) => v.len(),
            ArrayData::Bool(v) => v.len(),
            ArrayData::Str(v) => v.len(),
        }
    }
}

/// A numpy array: its shape and its elements in C order.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    /// The dimensions, outermost first; empty for a 0-d array.
    pub shape: Vec<usize>,
    /// The elements, row-major.
    pub data: ArrayData,
}

impl NdArray {
    /// The elements as f64, for any numeric or boolean dtype.
    pub fn to_f64(&self) -> Option<Vec<f64>> {
        match &self.data {
            ArrayData::Float(v) => Some(v.clone()),
            ArrayData::Int(v) => Some(v.iter().map(|&x| x as f64).collect()),
            ArrayData::Bool(v) => Some(v.iter().map(|&x| f64::from(u8::from(x))).collect()),
            ArrayData::Str(_) => None,
        }
    }

    /// The elements as i64, for integer and boolean dtypes.
    pub fn to_i64(&self) -> Option<Vec<i64>> {
        match &self.data {
            ArrayData::Int(v) => Some(v.clone()),
            ArrayData::Bool(v) => Some(v.iter().map(|&x| i64::from(x)).collect()),
            _ => None,
        }
    }
}

/// Element kinds the reader rebuilds.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Float,
    Signed,
    Unsigned,
    Bool,
    Unicode,
}

/// A `numpy.dtype` as its pickle describes it.
#[derive(Debug, Clone, PartialEq)]
struct Dtype {
    descr: String,
    kind: Kind,
    /// Bytes per element.
    itemsize: usize,
    big_endian: bool,
}

impl Dtype {
    fn parse(descr: &str) -> Result<Dtype, PickleError> {
        let unsupported = || PickleError::UnsupportedDtype(descr.to_string());
        let mut chars = descr.chars();
        let kind = match chars.next() {
            Some('f') => Kind::Float,
            Some('i') => Kind::Signed,
            Some('u') => Kind::Unsigned,
            Some('b') => Kind::Bool,
            Some('U') => Kind::Unicode,
            _ => return Err(unsupported()),
        };
        let width: usize = chars.as_str().parse().map_err(|_| unsupported())?;
        let itemsize = match kind {
            Kind::Float if width == 4 || width == 8 => width,
            Kind::Signed | Kind::Unsigned if matches!(width, 1 | 2 | 4 | 8) => width,
            Kind::Bool if width == 1 => 1,
            Kind::Unicode if width <= 1 << 20 => width * 4,
            _ => return Err(unsupported()),
        };
        Ok(Dtype {
            descr: descr.to_string(),
            kind,
            itemsize,
            big_endian: false,
        })
    }

    /// Decodes `count` elements from `raw`, whose length (`count * itemsize`) the
    /// caller has checked.
    fn decode(&self, raw: &[u8], count: usize) -> Result<ArrayData, PickleError> {
        if self.itemsize == 0 {
            // Only `U0` (empty strings) has no bytes per element.
            return Ok(ArrayData::Str(vec![String::new(); count]));
        }
        let chunks = raw.chunks_exact(self.itemsize);
        let be = self.big_endian;
        let word = |c: &[u8]| -> u64 {
            let mut b = [0u8; 8];
            if be {
                b[8 - c.len()..].copy_from_slice(c);
                u64::from_be_bytes(b)
            } else {
                b[..c.len()].copy_from_slice(c);
                u64::from_le_bytes(b)
            }
        };
        Ok(match self.kind {
            Kind::Float => ArrayData::Float(
                chunks
                    .map(|c| {
                        let w = word(c);
                        if c.len() == 4 {
                            f64::from(f32::from_bits(w as u32))
                        } else {
                            f64::from_bits(w)
                        }
                    })
                    .collect(),
            ),
            Kind::Signed => ArrayData::Int(
                chunks
                    .map(|c| {
                        let shift = 64 - 8 * c.len() as u32;
                        ((word(c) << shift) as i64) >> shift
                    })
                    .collect(),
            ),
            Kind::Unsigned => ArrayData::Int(
                chunks
                    .map(|c| {
                        i64::try_from(word(c))
                            .map_err(|_| PickleError::UnsupportedDtype(format!("{} value above i64::MAX", self.descr)))
                    })
                    .collect::<Result<_, _>>()?,
            ),
            Kind::Bool => ArrayData::Bool(chunks.map(|c| c[0] != 0).collect()),
            Kind::Unicode => ArrayData::Str(
                chunks
                    .map(|c| {
                        c.chunks_exact(4)
                            .map(|u| {
                                let u: [u8; 4] = u.try_into().expect("chunks_exact(4)");
                                if be {
                                    u32::from_be_bytes(u)
                                } else {
                                    u32::from_le_bytes(u)
                                }
                            })
                            .take_while(|&u| u != 0)
                            .map(|u| {
                                char::from_u32(u).ok_or_else(|| {
                                    PickleError::UnsupportedDtype(format!(
                                        "{} with invalid code point {u:#x}",
                                        self.descr
                                    ))
                                })
                            })
                            .collect::<Result<String, _>>()
                    })
                    .collect::<Result<_, _>>()?,
            ),
        })
    }
}

/// The callables the supported subset reduces.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Global {
    Reconstruct,
    NdarrayType,
    DtypeType,
    Scalar,
    CodecsEncode,
    /// `bytes`: protocol 2 writes an empty byte string as `bytes()`.
    Bytes,
}

impl Global {
    fn lookup(module: &str, name: &str) -> Option<Global> {
        let numpy_core = |m: &str| m == "numpy.core.multiarray" || m == "numpy._core.multiarray";
        match (module, name) {
            (m, "_reconstruct") if numpy_core(m) => Some(Global::Reconstruct),
            (m, "scalar") if numpy_core(m) => Some(Global::Scalar),
            ("numpy", "ndarray") => Some(Global::NdarrayType),
            ("numpy", "dtype") => Some(Global::DtypeType),
            ("_codecs", "encode") => Some(Global::CodecsEncode),
            ("__builtin__" | "builtins", "bytes") => Some(Global::Bytes),
            _ => None,
        }
    }
}

/// A numpy array between `_reconstruct` and the BUILD that fills it.
#[derive(Debug, Clone)]
enum ArrayState {
    Empty,
    Built(NdArray),
}

/// A stack or memo entry. Mutable containers are shared so that the memo sees the
/// APPENDs, SETITEMs and BUILDs applied after an object was memoized, as in Python.
#[derive(Debug, Clone)]
enum Obj {
    Mark,
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Rc<Vec<Obj>>),
    List(Rc<RefCell<Vec<Obj>>>),
    Dict(Rc<RefCell<Vec<(Obj, Obj)>>>),
    Global(Global),
    Dtype(Rc<RefCell<Dtype>>),
    Array(Rc<RefCell<ArrayState>>),
}

impl Obj {
    fn kind(&self) -> &'static str {
        match self {
            Obj::Mark => "mark",
            Obj::None => "None",
            Obj::Bool(_) => "bool",
            Obj::Int(_) => "int",
            Obj::Float(_) => "float",
            Obj::Str(_) => "str",
            Obj::Bytes(_) => "bytes",
            Obj::Tuple(_) => "tuple",
            Obj::List(_) => "list",
            Obj::Dict(_) => "dict",
            Obj::Global(_) => "global",
            Obj::Dtype(_) => "numpy.dtype",
            Obj::Array(_) => "numpy.ndarray",
        }
    }
}

/// Nesting deeper than this is rejected (it also stops self-referencing containers).
const MAX_DEPTH: usize = 64;

/// Decodes one pickle held in memory.
pub fn from_slice(data: &[u8]) -> Result<Value, PickleError> {
    let mut machine = Machine {
        data,
        pos: 0,
        stack: Vec::new(),
        memo: HashMap::new(),
        containers: Vec::new(),
    };
    // Converted while the machine, which breaks reference cycles on drop, still lives.
    let obj = machine.run()?;
    to_value(&obj, 0)
}

/// Converts the finished object into a plain value, rejecting leftovers such as a
/// bare global or an array that never got its BUILD.
fn to_value(obj: &Obj, depth: usize) -> Result<Value, PickleError> {
    let bad = |reason: String| PickleError::Malformed { offset: 0, reason };
    if depth > MAX_DEPTH {
        return Err(bad(format!("nesting deeper than {MAX_DEPTH} (or a self-reference)")));
    }
    let seq = |v: &[Obj]| v.iter().map(|o| to_value(o, depth + 1)).collect::<Result<Vec<_>, _>>();
    Ok(match obj {
        Obj::None => Value::None,
        Obj::Bool(b) => Value::Bool(*b),
        Obj::Int(i) => Value::Int(*i),
        Obj::Float(f) => Value::Float(*f),
        Obj::Str(s) => Value::Str(s.clone()),
        Obj::Bytes(b) => Value::Bytes(b.clone()),
        Obj::Tuple(t) => Value::Tuple(seq(t)?),
        Obj::List(l) => Value::List(seq(&l.borrow())?),
        Obj::Dict(d) => Value::Dict(
            d.borrow()
                .iter()
                .map(|(k, v)| Ok((to_value(k, depth + 1)?, to_value(v, depth + 1)?)))
                .collect::<Result<_, PickleError>>()?,
        ),
        Obj::Array(a) => match &*a.borrow() {
            ArrayState::Built(arr) => Value::Array(arr.clone()),
            ArrayState::Empty => return Err(bad("numpy array without its state (no BUILD)".into())),
        },
        other => return Err(bad(format!("a bare {} left in the result", other.kind()))),
    })
}

struct Machine<'a> {
    data: &'a [u8],
    pos: usize,
    stack: Vec<Obj>,
    memo: HashMap<u32, Obj>,
    /// Every list and dict made, so that dropping the machine can empty them: a pickle
    /// may put a container inside itself (through the memo), a cycle of `Rc`s that would
    /// otherwise never be freed (found by `cargo fuzz run pickle`).
    containers: Vec<Obj>,
}

impl Drop for Machine<'_> {
    fn drop(&mut self) {
        for c in self.containers.drain(..) {
            // Taken out, then dropped once the RefCell is no longer borrowed.
            match c {
                Obj::List(l) => drop(l.take()),
                Obj::Dict(d) => drop(d.take()),
                _ => {}
            }
        }
    }
}

/// The name `pickletools` gives an opcode we do not implement.
fn opcode_name(code: u8) -> &'static str {
    match code {
        b'I' => "INT",
        b'L' => "LONG",
        b'F' => "FLOAT",
        b'S' => "STRING",
        b'V' => "UNICODE",
        b'P' => "PERSID",
        b'Q' => "BINPERSID",
        b'l' => "LIST",
        b'o' => "OBJ",
        b'i' => "INST",
        0x81 => "NEWOBJ",
        0x82 => "EXT1",
        0x83 => "EXT2",
        0x84 => "EXT4",
        0x8f => "EMPTY_SET",
        0x90 => "ADDITEMS",
        0x91 => "FROZENSET",
        0x92 => "NEWOBJ_EX",
        0x96 => "BYTEARRAY8",
        0x97 => "NEXT_BUFFER",
        0x98 => "READONLY_BUFFER",
        _ => "unknown",
    }
}

impl<'a> Machine<'a> {
    fn malformed(&self, offset: usize, reason: impl Into<String>) -> PickleError {
        PickleError::Malformed {
            offset,
            reason: reason.into(),
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], PickleError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len());
        let end = end.ok_or(PickleError::Truncated(self.data.len()))?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, PickleError> {
        Ok(self.take(1)?[0])
    }

    fn u32(&mut self) -> Result<u32, PickleError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }

    fn u64_len(&mut self) -> Result<usize, PickleError> {
        let n = u64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes"));
        usize::try_from(n).map_err(|_| PickleError::Truncated(self.data.len()))
    }

    fn line(&mut self) -> Result<&'a str, PickleError> {
        let start = self.pos;
        let rest = &self.data[start..];
        let nl = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or(PickleError::Truncated(self.data.len()))?;
        self.pos = start + nl + 1;
        std::str::from_utf8(&rest[..nl]).map_err(|_| self.malformed(start, "non-UTF-8 text line"))
    }

    fn utf8(&self, offset: usize, b: &[u8]) -> Result<String, PickleError> {
        String::from_utf8(b.to_vec()).map_err(|_| self.malformed(offset, "string is not UTF-8"))
    }

    /// Pushes a new list or dict, noted for [`Drop`].
    fn push_container(&mut self, c: Obj) {
        self.containers.push(c.clone());
        self.stack.push(c);
    }

    fn pop(&mut self, offset: usize) -> Result<Obj, PickleError> {
        match self.stack.pop() {
            Some(Obj::Mark) | None => Err(self.malformed(offset, "stack underflow")),
            Some(o) => Ok(o),
        }
    }

    fn top(&mut self, offset: usize) -> Result<&mut Obj, PickleError> {
        match self.stack.last_mut() {
            Some(Obj::Mark) | None => Err(PickleError::Malformed {
                offset,
                reason: "stack underflow".into(),
            }),
            Some(o) => Ok(o),
        }
    }

    fn pop_mark(&mut self, offset: usize) -> Result<Vec<Obj>, PickleError> {
        let m = self
            .stack
            .iter()
            .rposition(|o| matches!(o, Obj::Mark))
            .ok_or_else(|| self.malformed(offset, "no MARK on the stack"))?;
        let items = self.stack.split_off(m + 1);
        self.stack.pop();
        Ok(items)
    }

    /// The decimal memo index that text-protocol PUT and GET carry on their own line.
    fn line_index(&mut self, offset: usize, opcode: &str) -> Result<u32, PickleError> {
        let line = self.line()?;
        line.trim()
            .parse()
            .map_err(|_| self.malformed(offset, format!("{opcode} index is not a number")))
    }

    fn memo_put(&mut self, offset: usize, index: u32) -> Result<(), PickleError> {
        let top = self.top(offset)?.clone();
        self.memo.insert(index, top);
        Ok(())
    }

    fn memo_get(&mut self, offset: usize, index: u32) -> Result<(), PickleError> {
        let o = self
            .memo
            .get(&index)
            .cloned()
            .ok_or_else(|| self.malformed(offset, format!("memo index {index} never stored")))?;
        self.stack.push(o);
        Ok(())
    }

    fn global(&mut self, offset: usize, module: &str, name: &str) -> Result<(), PickleError> {
        let g = Global::lookup(module, name).ok_or_else(|| PickleError::UnsupportedGlobal {
            module: module.to_string(),
            name: name.to_string(),
            offset,
        })?;
        self.stack.push(Obj::Global(g));
        Ok(())
    }

    fn append(&mut self, offset: usize, items: Vec<Obj>) -> Result<(), PickleError> {
        match self.top(offset)? {
            Obj::List(l) => {
                l.borrow_mut().extend(items);
                Ok(())
            }
            other => {
                let k = other.kind();
                Err(self.malformed(offset, format!("APPEND to a {k}")))
            }
        }
    }

    fn set_items(&mut self, offset: usize, items: Vec<Obj>) -> Result<(), PickleError> {
        if !items.len().is_multiple_of(2) {
            return Err(self.malformed(offset, "odd number of items for a dict"));
        }
        let mut pairs = Vec::with_capacity(items.len() / 2);
        let mut it = items.into_iter();
        while let (Some(k), Some(v)) = (it.next(), it.next()) {
            pairs.push((k, v));
        }
        match self.top(offset)? {
            Obj::Dict(d) => {
                let mut d = d.borrow_mut();
                for (k, v) in pairs {
                    // Python semantics: a repeated key replaces the earlier value.
                    match d.iter_mut().find(|(ek, _)| same_key(ek, &k)) {
                        Some(slot) => slot.1 = v,
                        None => d.push((k, v)),
                    }
                }
                Ok(())
            }
            other => {
                let k = other.kind();
                Err(self.malformed(offset, format!("SETITEM on a {k}")))
            }
        }
    }

    fn reduce(&mut self, offset: usize) -> Result<(), PickleError> {
        let args = self.pop(offset)?;
        let callable = self.pop(offset)?;
        let Obj::Tuple(args) = args else {
            return Err(self.malformed(offset, format!("REDUCE arguments are a {}", args.kind())));
        };
        let Obj::Global(g) = callable else {
            return Err(self.malformed(offset, format!("REDUCE on a {}", callable.kind())));
        };
        let result = match (g, args.as_slice()) {
            (Global::Reconstruct, [Obj::Global(Global::NdarrayType), ..]) => {
                Obj::Array(Rc::new(RefCell::new(ArrayState::Empty)))
            }
            (Global::DtypeType, [Obj::Str(descr), ..]) => Obj::Dtype(Rc::new(RefCell::new(Dtype::parse(descr)?))),
            (Global::Scalar, [Obj::Dtype(dt), Obj::Bytes(raw)]) => scalar(offset, &dt.borrow(), raw)?,
            (Global::CodecsEncode, [Obj::Str(s), Obj::Str(enc)]) if enc == "latin1" || enc == "latin-1" => {
                let bytes = s
                    .chars()
                    .map(|c| u8::try_from(u32::from(c)))
                    .collect::<Result<Vec<u8>, _>>()
                    .map_err(|_| self.malformed(offset, "_codecs.encode of a non-latin1 string"))?;
                Obj::Bytes(bytes)
            }
            (Global::Bytes, []) => Obj::Bytes(Vec::new()),
            (g, a) => {
                let kinds: Vec<&str> = a.iter().map(Obj::kind).collect();
                return Err(self.malformed(offset, format!("unsupported call {g:?}({})", kinds.join(", "))));
            }
        };
        self.stack.push(result);
        Ok(())
    }

    fn build(&mut self, offset: usize) -> Result<(), PickleError> {
        let state = self.pop(offset)?;
        let target = self.top(offset)?.clone();
        let Obj::Tuple(state) = state else {
            return Err(self.malformed(offset, format!("BUILD state is a {}", state.kind())));
        };
        match target {
            Obj::Dtype(dt) => {
                // (version, byteorder, subarray, names, fields, elsize, alignment, flags)
                match state.get(1) {
                    Some(Obj::Str(order)) => dt.borrow_mut().big_endian = order == ">",
                    _ => return Err(self.malformed(offset, "dtype state without a byte order")),
                }
                if let Some(&Obj::Int(elsize)) = state.get(5) {
                    // -1 means "the descr's size"; otherwise it must agree with it.
                    let d = dt.borrow();
                    if elsize >= 0 && usize::try_from(elsize).ok() != Some(d.itemsize) {
                        return Err(PickleError::UnsupportedDtype(format!(
                            "{} with element size {elsize}",
                            d.descr
                        )));
                    }
                }
                if state.iter().skip(2).take(3).any(|o| !matches!(o, Obj::None)) {
                    let d = dt.borrow().descr.clone();
                    return Err(PickleError::UnsupportedDtype(format!("{d} with fields or subarrays")));
                }
                Ok(())
            }
            Obj::Array(arr) => {
                let built = self.array_from_state(offset, &state)?;
                *arr.borrow_mut() = ArrayState::Built(built);
                Ok(())
            }
            other => Err(self.malformed(offset, format!("BUILD on a {}", other.kind()))),
        }
    }

    /// numpy's `ndarray.__setstate__((version, shape, dtype, is_fortran, rawdata))`.
    fn array_from_state(&self, offset: usize, state: &[Obj]) -> Result<NdArray, PickleError> {
        let (shape, dtype, fortran, raw) = match state {
            [Obj::Int(1), s, Obj::Dtype(d), f, r] | [s, Obj::Dtype(d), f, r] => (s, d, f, r),
            _ => return Err(self.malformed(offset, "ndarray state is not (version, shape, dtype, fortran, data)")),
        };
        let Obj::Tuple(shape) = shape else {
            return Err(self.malformed(offset, "ndarray shape is not a tuple"));
        };
        let shape: Vec<usize> = shape
            .iter()
            .map(|d| match d {
                Obj::Int(n) => usize::try_from(*n).ok(),
                _ => None,
            })
            .collect::<Option<_>>()
            .ok_or_else(|| self.malformed(offset, "ndarray shape holds a non-integer or negative size"))?;
        let fortran = match fortran {
            Obj::Bool(b) => *b,
            Obj::Int(i) => *i != 0,
            _ => return Err(self.malformed(offset, "ndarray order flag is not a bool")),
        };
        let raw = match raw {
            Obj::Bytes(b) => b.as_slice(),
            Obj::List(_) => {
                return Err(PickleError::UnsupportedDtype("object array (dtype O)".into()));
            }
            other => return Err(self.malformed(offset, format!("ndarray data is a {}", other.kind()))),
        };
        let dtype = dtype.borrow();
        let count = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        let expected = count.and_then(|c| c.checked_mul(dtype.itemsize));
        if expected != Some(raw.len()) {
            return Err(self.malformed(
                offset,
                format!(
                    "ndarray {:?} of {} needs {:?} bytes, the pickle holds {}",
                    shape,
                    dtype.descr,
                    expected,
                    raw.len()
                ),
            ));
        }
        let data = dtype.decode(raw, count.unwrap_or(0))?;
        let data = if fortran && shape.len() > 1 {
            to_c_order(data, &shape)
        } else {
            data
        };
        Ok(NdArray { shape, data })
    }

    fn run(&mut self) -> Result<Obj, PickleError> {
        loop {
            let offset = self.pos;
            let code = self.u8()?;
            match code {
                0x80 => {
                    let proto = self.u8()?;
                    if !(2..=4).contains(&proto) {
                        return Err(self.malformed(offset, format!("protocol {proto} (supported: 2, 3, 4)")));
                    }
                }
                0x95 => {
                    self.take(8)?; // FRAME: the length is only a read-ahead hint
                }
                b'.' => {
                    let result = self.pop(offset)?;
                    if !self.stack.is_empty() {
                        return Err(self.malformed(offset, "objects left on the stack at STOP"));
                    }
                    return Ok(result);
                }
                b'(' => self.stack.push(Obj::Mark),
                b'0' => {
                    self.pop(offset)?;
                }
                b'1' => {
                    self.pop_mark(offset)?;
                }
                b'2' => {
                    let top = self.top(offset)?.clone();
                    self.stack.push(top);
                }
                b'N' => self.stack.push(Obj::None),
                0x88 => self.stack.push(Obj::Bool(true)),
                0x89 => self.stack.push(Obj::Bool(false)),
                b'J' => {
                    let v = i32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes"));
                    self.stack.push(Obj::Int(i64::from(v)));
                }
                b'K' => {
                    let v = self.u8()?;
                    self.stack.push(Obj::Int(i64::from(v)));
                }
                b'M' => {
                    let v = u16::from_le_bytes(self.take(2)?.try_into().expect("2 bytes"));
                    self.stack.push(Obj::Int(i64::from(v)));
                }
                0x8a | 0x8b => {
                    let n = if code == 0x8a {
                        usize::from(self.u8()?)
                    } else {
                        self.u32()? as usize
                    };
                    let bytes = self.take(n)?;
                    self.stack.push(Obj::Int(
                        long_from_le(bytes).ok_or_else(|| self.malformed(offset, "integer does not fit in 64 bits"))?,
                    ));
                }
                b'G' => {
                    let v = f64::from_be_bytes(self.take(8)?.try_into().expect("8 bytes"));
                    self.stack.push(Obj::Float(v));
                }
                b'X' | 0x8c | 0x8d => {
                    let n = match code {
                        b'X' => self.u32()? as usize,
                        0x8c => usize::from(self.u8()?),
                        _ => self.u64_len()?,
                    };
                    let b = self.take(n)?;
                    let s = self.utf8(offset, b)?;
                    self.stack.push(Obj::Str(s));
                }
                b'B' | b'C' | 0x8e | b'T' | b'U' => {
                    let n = match code {
                        b'B' | b'T' => self.u32()? as usize,
                        b'C' | b'U' => usize::from(self.u8()?),
                        _ => self.u64_len()?,
                    };
                    let b = self.take(n)?.to_vec();
                    self.stack.push(Obj::Bytes(b));
                }
                b')' => self.stack.push(Obj::Tuple(Rc::new(Vec::new()))),
                b't' => {
                    let items = self.pop_mark(offset)?;
                    self.stack.push(Obj::Tuple(Rc::new(items)));
                }
                0x85..=0x87 => {
                    let n = usize::from(code - 0x84);
                    if self.stack.len() < n
                        || self.stack[self.stack.len() - n..]
                            .iter()
                            .any(|o| matches!(o, Obj::Mark))
                    {
                        return Err(self.malformed(offset, "stack underflow"));
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    self.stack.push(Obj::Tuple(Rc::new(items)));
                }
                b']' => self.push_container(Obj::List(Rc::default())),
                b'a' => {
                    let item = self.pop(offset)?;
                    self.append(offset, vec![item])?;
                }
                b'e' => {
                    let items = self.pop_mark(offset)?;
                    self.append(offset, items)?;
                }
                b'}' => self.push_container(Obj::Dict(Rc::default())),
                b'd' => {
                    let items = self.pop_mark(offset)?;
                    self.push_container(Obj::Dict(Rc::default()));
                    self.set_items(offset, items)?;
                }
                b's' => {
                    let v = self.pop(offset)?;
                    let k = self.pop(offset)?;
                    self.set_items(offset, vec![k, v])?;
                }
                b'u' => {
                    let items = self.pop_mark(offset)?;
                    self.set_items(offset, items)?;
                }
                b'c' => {
                    let module = self.line()?.to_string();
                    let name = self.line()?.to_string();
                    self.global(offset, &module, &name)?;
                }
                0x93 => {
                    let name = self.pop(offset)?;
                    let module = self.pop(offset)?;
                    match (module, name) {
                        (Obj::Str(m), Obj::Str(n)) => self.global(offset, &m, &n)?,
                        _ => return Err(self.malformed(offset, "STACK_GLOBAL without two strings")),
                    }
                }
                b'R' => self.reduce(offset)?,
                b'b' => self.build(offset)?,
                b'p' => {
                    let idx = self.line_index(offset, "PUT")?;
                    self.memo_put(offset, idx)?;
                }
                b'q' => {
                    let idx = u32::from(self.u8()?);
                    self.memo_put(offset, idx)?;
                }
                b'r' => {
                    let idx = self.u32()?;
                    self.memo_put(offset, idx)?;
                }
                0x94 => {
                    let idx = u32::try_from(self.memo.len()).map_err(|_| self.malformed(offset, "memo overflow"))?;
                    self.memo_put(offset, idx)?;
                }
                b'g' => {
                    let idx = self.line_index(offset, "GET")?;
                    self.memo_get(offset, idx)?;
                }
                b'h' => {
                    let idx = u32::from(self.u8()?);
                    self.memo_get(offset, idx)?;
                }
                b'j' => {
                    let idx = self.u32()?;
                    self.memo_get(offset, idx)?;
                }
                other => {
                    return Err(PickleError::UnsupportedOpcode {
                        code: other,
                        name: opcode_name(other),
                        offset,
                    });
                }
            }
        }
    }
}

/// Whether two dict keys are equal the way Python compares the scalar kinds we allow.
fn same_key(a: &Obj, b: &Obj) -> bool {
    match (a, b) {
        (Obj::Str(x), Obj::Str(y)) => x == y,
        (Obj::Bytes(x), Obj::Bytes(y)) => x == y,
        (Obj::Int(x), Obj::Int(y)) => x == y,
        (Obj::Bool(x), Obj::Bool(y)) => x == y,
        (Obj::None, Obj::None) => true,
        _ => false,
    }
}

/// LONG1/LONG4 payloads: little-endian two's complement of any length.
fn long_from_le(bytes: &[u8]) -> Option<i64> {
    if bytes.is_empty() {
        return Some(0);
    }
    let negative = bytes[bytes.len() - 1] & 0x80 != 0;
    let fill = if negative { 0xff } else { 0 };
    if bytes.len() > 8 {
        // Longer encodings fit only if the extra bytes are pure sign extension.
        let (low, high) = bytes.split_at(8);
        if high.iter().any(|&b| b != fill) || (low[7] & 0x80 != 0) != negative {
            return None;
        }
        return Some(i64::from_le_bytes(low.try_into().ok()?));
    }
    let mut b = [fill; 8];
    b[..bytes.len()].copy_from_slice(bytes);
    Some(i64::from_le_bytes(b))
}

/// `numpy.core.multiarray.scalar(dtype, bytes)`: a numpy scalar, as the plain value.
fn scalar(offset: usize, dtype: &Dtype, raw: &[u8]) -> Result<Obj, PickleError> {
    if raw.len() != dtype.itemsize {
        return Err(PickleError::Malformed {
            offset,
            reason: format!("numpy scalar of {} with {} bytes", dtype.descr, raw.len()),
        });
    }
    Ok(match dtype.decode(raw, 1)? {
        ArrayData::Float(v) => Obj::Float(v[0]),
        ArrayData::Int(v) => Obj::Int(v[0]),
        ArrayData::Bool(v) => Obj::Bool(v[0]),
        ArrayData::Str(mut v) => Obj::Str(v.pop().unwrap_or_default()),
    })
}

/// Reorders Fortran-ordered elements into C order.
fn to_c_order(data: ArrayData, shape: &[usize]) -> ArrayData {
    let n = data.len();
    // Column-major strides, then each C-order index maps to its Fortran position.
    let mut f_strides = vec![1usize; shape.len()];
    for i in 1..shape.len() {
        f_strides[i] = f_strides[i - 1] * shape[i - 1];
    }
    let source = |c: usize| {
        let mut rem = c;
        let mut pos = 0;
        for axis in (0..shape.len()).rev() {
            pos += (rem % shape[axis]) * f_strides[axis];
            rem /= shape[axis];
        }
        pos
    };
    fn gather<T: Clone>(v: &[T], n: usize, source: impl Fn(usize) -> usize) -> Vec<T> {
        (0..n).map(|c| v[source(c)].clone()).collect()
    }
    match data {
        ArrayData::Float(v) => ArrayData::Float(gather(&v, n, source)),
        ArrayData::Int(v) => ArrayData::Int(gather(&v, n, source)),
        ArrayData::Bool(v) => ArrayData::Bool(gather(&v, n, source)),
        ArrayData::Str(v) => ArrayData::Str(gather(&v, n, source)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_encodings() {
        assert_eq!(long_from_le(&[]), Some(0));
        assert_eq!(long_from_le(&[0xff]), Some(-1));
        assert_eq!(long_from_le(&[0x00, 0x01]), Some(256));
        assert_eq!(
            long_from_le(&[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x7f, 0x00]),
            Some(i64::MAX)
        );
        assert_eq!(long_from_le(&[0, 0, 0, 0, 0, 0, 0, 0, 1]), None);
    }

    #[test]
    fn fortran_order_is_transposed_to_c() {
        // A 2x3 array [[1,2,3],[4,5,6]] stored column-major is 1 4 2 5 3 6.
        let f = ArrayData::Int(vec![1, 4, 2, 5, 3, 6]);
        assert_eq!(to_c_order(f, &[2, 3]), ArrayData::Int(vec![1, 2, 3, 4, 5, 6]));
    }

    #[test]
    fn a_list_that_contains_itself_is_refused_and_freed() {
        // EMPTY_LIST, BINPUT 0, BINGET 0, APPEND, STOP: `l = []; l.append(l)`.
        let data = b"\x80\x02]q\x00h\x00a.";
        let e = from_slice(data).unwrap_err();
        assert!(e.to_string().contains("self-reference"), "{e}");
        let mut m = Machine { data, pos: 0, stack: Vec::new(), memo: HashMap::new(), containers: Vec::new() };
        let Ok(Obj::List(l)) = m.run() else { panic!("not a list") };
        let weak = Rc::downgrade(&l);
        drop((l, m));
        assert!(weak.upgrade().is_none(), "the cycle outlived the machine");
    }

    #[test]
    fn unknown_opcode_and_truncation_are_errors() {
        // Protocol 2, then INST (protocol 0, outside the subset).
        let err = from_slice(&[0x80, 2, b'i']).unwrap_err();
        assert!(
            matches!(
                err,
                PickleError::UnsupportedOpcode {
                    code: b'i',
                    name: "INST",
                    offset: 2
                }
            ),
            "{err}"
        );
        assert_eq!(from_slice(&[0x80, 2, b'J', 1]).unwrap_err(), PickleError::Truncated(4));
        assert!(from_slice(&[0x80, 2]).is_err());
    }

    #[test]
    fn unknown_global_is_named() {
        let err = from_slice(b"\x80\x02cos\nsystem\n.").unwrap_err();
        assert_eq!(err.to_string(), "unsupported pickle global os.system at byte 2");
    }

    #[test]
    fn array_size_is_checked_before_decoding() {
        // A (1000000000,) f8 array with 8 bytes of data must be refused, not allocated.
        let mut p = b"\x80\x02cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\nK\x00\x85C\x01b\x87R".to_vec();
        p.extend_from_slice(b"(K\x01J\x00\xca\x9a\x3b\x85cnumpy\ndtype\nX\x02\x00\x00\x00f8\x89\x88\x87R");
        p.extend_from_slice(b"(K\x03X\x01\x00\x00\x00<NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tb");
        p.extend_from_slice(b"\x89C\x08\x00\x00\x00\x00\x00\x00\xf0\x3ftb.");
        let err = from_slice(&p).unwrap_err();
        assert!(
            err.to_string()
                .contains("needs Some(8000000000) bytes, the pickle holds 8"),
            "{err}"
        );
    }
}
