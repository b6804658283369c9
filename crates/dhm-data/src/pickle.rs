//! A minimal pickle reader and writer for numpy arrays (the reference
//! `depthmap<cam>.pkl` files).
//!
//! The reader is a small pickle virtual machine that understands exactly what
//! `pickle.dump(ndarray)` emits with protocols 2-5, numpy 1.x and 2.x, and
//! Python 2's protocol 2:
//! - `numpy.core.multiarray._reconstruct` (also `numpy._core.multiarray`)
//!   applied to `(numpy.ndarray, (0,), b'b')`, then `BUILD` with the state
//!   `(version, shape, dtype, is_fortran, raw_bytes)` (or the 4-tuple without
//!   version); the raw bytes are `BINBYTES*`, a Python 2 `BINSTRING`, or
//!   `_codecs.encode(str, 'latin1')` (what Python 3 emits for protocol 2);
//! - `numpy._core.numeric._frombuffer(buffer, dtype, shape, order)`
//!   (protocol 5, buffer in-band as `BYTEARRAY8`/`BINBYTES*`);
//! - `numpy.dtype(name, align, copy)` then `BUILD` with
//!   `(3, byteorder, ...)`; float and integer kinds, little and big endian.
//!
//! Anything else (other opcodes, other globals, object arrays) is a
//! [`DataError::Binary`] naming the opcode and its byte offset.

use std::path::Path;
use std::rc::Rc;

use serde::{Deserialize, Serialize};

use dhm_raster::DepthMap;

use crate::error::{DataError, read_bytes, write_bytes};

/// A numeric numpy array, converted to `f64`, in C (row-major) order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NumpyArray {
    /// numpy `shape`.
    pub shape: Vec<usize>,
    /// Elements in C order (`shape.iter().product()` of them).
    pub values: Vec<f64>,
}

/// Element type of a numpy dtype we can read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
    F4,
    F8,
    I1,
    I2,
    I4,
    I8,
    U1,
    U2,
    U4,
    U8,
}

impl Scalar {
    fn size(self) -> usize {
        match self {
            Scalar::I1 | Scalar::U1 => 1,
            Scalar::I2 | Scalar::U2 => 2,
            Scalar::F4 | Scalar::I4 | Scalar::U4 => 4,
            Scalar::F8 | Scalar::I8 | Scalar::U8 => 8,
        }
    }

    fn decode(self, bytes: &[u8], big_endian: bool) -> f64 {
        let mut b = [0u8; 8];
        let n = self.size();
        b[..n].copy_from_slice(&bytes[..n]);
        if big_endian {
            b[..n].reverse();
        }
        match self {
            Scalar::F4 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::F8 => f64::from_le_bytes(b),
            Scalar::I1 => b[0] as i8 as f64,
            Scalar::I2 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::I4 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::I8 => i64::from_le_bytes(b) as f64,
            Scalar::U1 => b[0] as f64,
            Scalar::U2 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::U4 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::U8 => u64::from_le_bytes(b) as f64,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Dtype {
    scalar: Scalar,
    big_endian: bool,
}

/// Parses a numpy dtype name: `f4`, `<f8`, `>i2`, `float32`, `|u1`, ...
fn parse_dtype_name(name: &str) -> Option<Dtype> {
    let (big_endian, rest) = match name.as_bytes().first()? {
        b'<' | b'=' | b'|' => (false, &name[1..]),
        b'>' => (true, &name[1..]),
        _ => (false, name),
    };
    let scalar = match rest {
        "f4" | "float32" => Scalar::F4,
        "f8" | "float64" => Scalar::F8,
        "i1" | "int8" => Scalar::I1,
        "i2" | "int16" => Scalar::I2,
        "i4" | "int32" => Scalar::I4,
        "i8" | "int64" => Scalar::I8,
        "u1" | "uint8" => Scalar::U1,
        "u2" | "uint16" => Scalar::U2,
        "u4" | "uint32" => Scalar::U4,
        "u8" | "uint64" => Scalar::U8,
        _ => return None,
    };
    Some(Dtype { scalar, big_endian })
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Callable {
    Reconstruct,
    NdarrayType,
    DtypeType,
    CodecsEncode,
    FromBuffer,
}

#[derive(Clone, Debug)]
enum Value {
    Mark,
    None,
    Bool(bool),
    Int(i64),
    Str(Rc<str>),
    Bytes(Rc<[u8]>),
    Tuple(Rc<[Value]>),
    Global(Callable),
    Dtype(Dtype),
    /// `_reconstruct(...)` result, waiting for its `BUILD`.
    EmptyArray,
    Array(Rc<NumpyArray>),
}

impl Value {
    fn kind(&self) -> &'static str {
        match self {
            Value::Mark => "mark",
            Value::None => "None",
            Value::Bool(_) => "bool",
            Value::Int(_) => "int",
            Value::Str(_) => "str",
            Value::Bytes(_) => "bytes",
            Value::Tuple(_) => "tuple",
            Value::Global(_) => "global",
            Value::Dtype(_) => "dtype",
            Value::EmptyArray => "empty ndarray",
            Value::Array(_) => "ndarray",
        }
    }
}

struct Machine<'a> {
    path: &'a Path,
    data: &'a [u8],
    pos: usize,
    /// Offset of the opcode being executed (for errors).
    op_offset: usize,
    op_name: &'static str,
    stack: Vec<Value>,
    memo: std::collections::HashMap<u32, Value>,
}

impl<'a> Machine<'a> {
    fn err(&self, message: impl Into<String>) -> DataError {
        DataError::binary(
            self.path,
            self.op_offset,
            format!("pickle opcode {}: {}", self.op_name, message.into()),
        )
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], DataError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len());
        match end {
            Some(end) => {
                let s = &self.data[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(self.err(format!(
                "truncated: needs {n} more bytes at byte {}",
                self.pos
            ))),
        }
    }

    fn u8(&mut self) -> Result<u8, DataError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, DataError> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Result<u32, DataError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self) -> Result<u64, DataError> {
        let b = self.take(8)?;
        Ok(u64::from_le_bytes(b.try_into().expect("8 bytes")))
    }
    fn len64(&mut self) -> Result<usize, DataError> {
        let n = self.u64()?;
        usize::try_from(n).map_err(|_| self.err("length does not fit in memory"))
    }

    fn line(&mut self) -> Result<&'a str, DataError> {
        let rest = &self.data[self.pos..];
        let end = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or_else(|| self.err("truncated: missing newline"))?;
        self.pos += end + 1;
        std::str::from_utf8(&rest[..end]).map_err(|_| self.err("name is not UTF-8"))
    }

    fn utf8(&mut self, n: usize) -> Result<Value, DataError> {
        let b = self.take(n)?;
        let s = std::str::from_utf8(b).map_err(|_| self.err("string is not UTF-8"))?;
        Ok(Value::Str(Rc::from(s)))
    }

    fn pop(&mut self) -> Result<Value, DataError> {
        match self.stack.pop() {
            Some(Value::Mark) | None => Err(self.err("stack underflow")),
            Some(v) => Ok(v),
        }
    }

    fn pop_to_mark(&mut self) -> Result<Vec<Value>, DataError> {
        let mark = self
            .stack
            .iter()
            .rposition(|v| matches!(v, Value::Mark))
            .ok_or_else(|| self.err("no MARK on the stack"))?;
        let items = self.stack.split_off(mark + 1);
        self.stack.pop();
        Ok(items)
    }

    fn top(&self) -> Result<&Value, DataError> {
        match self.stack.last() {
            Some(Value::Mark) | None => Err(self.err("stack underflow")),
            Some(v) => Ok(v),
        }
    }

    fn global(&self, module: &str, name: &str) -> Result<Callable, DataError> {
        let numpy_core = |m: &str, sub: &str| {
            m == format!("numpy.core.{sub}") || m == format!("numpy._core.{sub}")
        };
        match name {
            "_reconstruct" if numpy_core(module, "multiarray") => Ok(Callable::Reconstruct),
            "_frombuffer" if numpy_core(module, "numeric") => Ok(Callable::FromBuffer),
            "ndarray" if module == "numpy" => Ok(Callable::NdarrayType),
            "dtype" if module == "numpy" => Ok(Callable::DtypeType),
            "encode" if module == "_codecs" => Ok(Callable::CodecsEncode),
            _ => Err(self.err(format!("unsupported global `{module}.{name}`"))),
        }
    }

    fn text(&self, v: &Value, what: &str) -> Result<String, DataError> {
        match v {
            Value::Str(s) => Ok(s.to_string()),
            // Python 2 `str` (BINSTRING): latin-1.
            Value::Bytes(b) => Ok(b.iter().map(|&c| c as char).collect()),
            other => Err(self.err(format!("{what}: expected a string, found {}", other.kind()))),
        }
    }

    fn shape(&self, v: &Value) -> Result<Vec<usize>, DataError> {
        match v {
            Value::Tuple(items) => items
                .iter()
                .map(|d| match d {
                    Value::Int(n) if *n >= 0 => Ok(*n as usize),
                    other => Err(self.err(format!(
                        "shape entry: expected a non-negative int, found {}",
                        other.kind()
                    ))),
                })
                .collect(),
            other => Err(self.err(format!("shape: expected a tuple, found {}", other.kind()))),
        }
    }

    fn array(
        &self,
        shape: Vec<usize>,
        dtype: Dtype,
        fortran: bool,
        raw: &[u8],
    ) -> Result<NumpyArray, DataError> {
        let count = shape
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d))
            .ok_or_else(|| self.err("shape overflows"))?;
        let size = dtype.scalar.size();
        if count.checked_mul(size) != Some(raw.len()) {
            return Err(self.err(format!(
                "array data has {} bytes, shape {shape:?} of {size}-byte elements needs {}",
                raw.len(),
                count.saturating_mul(size)
            )));
        }
        let stored: Vec<f64> = raw
            .chunks_exact(size)
            .map(|c| dtype.scalar.decode(c, dtype.big_endian))
            .collect();
        let values = if fortran && shape.len() > 1 {
            // C index -> Fortran offset: walk C order keeping a multi-index.
            let n = shape.len();
            let mut f_stride = vec![1usize; n];
            for k in 1..n {
                f_stride[k] = f_stride[k - 1] * shape[k - 1];
            }
            let mut index = vec![0usize; n];
            let mut out = Vec::with_capacity(count);
            for _ in 0..count {
                out.push(stored[(0..n).map(|k| index[k] * f_stride[k]).sum::<usize>()]);
                for k in (0..n).rev() {
                    index[k] += 1;
                    if index[k] < shape[k] {
                        break;
                    }
                    index[k] = 0;
                }
            }
            out
        } else {
            stored
        };
        Ok(NumpyArray { shape, values })
    }

    fn reduce(&self, callable: Callable, args: &[Value]) -> Result<Value, DataError> {
        match callable {
            Callable::Reconstruct => match args {
                [Value::Global(Callable::NdarrayType), _, _] => Ok(Value::EmptyArray),
                _ => Err(self.err("_reconstruct: expected (numpy.ndarray, shape, typecode)")),
            },
            Callable::DtypeType => {
                let name = args.first().ok_or_else(|| self.err("dtype: no name"))?;
                let name = self.text(name, "dtype name")?;
                parse_dtype_name(&name)
                    .map(Value::Dtype)
                    .ok_or_else(|| self.err(format!("unsupported dtype `{name}`")))
            }
            Callable::CodecsEncode => match args {
                [Value::Str(s), enc]
                    if matches!(self.text(enc, "encoding")?.as_str(), "latin1" | "latin-1") =>
                {
                    s.chars()
                        .map(|c| {
                            u8::try_from(c as u32)
                                .map_err(|_| self.err("latin-1 string has a char > 255"))
                        })
                        .collect::<Result<Vec<u8>, _>>()
                        .map(|b| Value::Bytes(b.into()))
                }
                _ => Err(self.err("_codecs.encode: expected (str, 'latin1')")),
            },
            Callable::FromBuffer => match args {
                [Value::Bytes(buf), Value::Dtype(dtype), shape, order] => {
                    let shape = self.shape(shape)?;
                    let fortran = match self.text(order, "order")?.as_str() {
                        "C" => false,
                        "F" => true,
                        o => return Err(self.err(format!("unsupported order `{o}`"))),
                    };
                    Ok(Value::Array(Rc::new(
                        self.array(shape, *dtype, fortran, buf)?,
                    )))
                }
                _ => Err(self.err("_frombuffer: expected (buffer, dtype, shape, order)")),
            },
            Callable::NdarrayType => {
                Err(self.err("calling numpy.ndarray directly is not supported"))
            }
        }
    }

    fn build(&self, object: Value, state: Value) -> Result<Value, DataError> {
        let Value::Tuple(state) = state else {
            return Err(self.err(format!(
                "BUILD state: expected a tuple, found {}",
                state.kind()
            )));
        };
        match object {
            Value::Dtype(mut dtype) => {
                // (version, byteorder, subdescr, names, fields, elsize, alignment, flags)
                if let Some(order) = state.get(1) {
                    match self.text(order, "dtype byteorder")?.as_str() {
                        "<" | "=" | "|" => dtype.big_endian = false,
                        ">" => dtype.big_endian = true,
                        o => return Err(self.err(format!("unsupported byteorder `{o}`"))),
                    }
                }
                Ok(Value::Dtype(dtype))
            }
            Value::EmptyArray => {
                let fields: &[Value] = match state.len() {
                    5 => &state[1..],
                    4 => &state[..],
                    n => {
                        return Err(
                            self.err(format!("ndarray state has {n} entries, expected 4 or 5"))
                        );
                    }
                };
                let shape = self.shape(&fields[0])?;
                let Value::Dtype(dtype) = fields[1] else {
                    return Err(
                        self.err(format!("ndarray state dtype: found {}", fields[1].kind()))
                    );
                };
                let fortran = match fields[2] {
                    Value::Bool(b) => b,
                    Value::Int(i) => i != 0,
                    ref other => {
                        return Err(self.err(format!("is_fortran: found {}", other.kind())));
                    }
                };
                let Value::Bytes(raw) = &fields[3] else {
                    return Err(self.err(format!(
                        "ndarray data: expected bytes, found {} (object arrays are not supported)",
                        fields[3].kind()
                    )));
                };
                Ok(Value::Array(Rc::new(
                    self.array(shape, dtype, fortran, raw)?,
                )))
            }
            other => Err(self.err(format!("BUILD on unsupported object {}", other.kind()))),
        }
    }

    fn run(&mut self) -> Result<NumpyArray, DataError> {
        loop {
            self.op_offset = self.pos;
            self.op_name = "<end of data>";
            let op = self.u8()?;
            self.op_name = opcode_name(op);
            match op {
                0x80 => {
                    let proto = self.u8()?;
                    if proto > 5 {
                        return Err(self.err(format!("unsupported protocol {proto}")));
                    }
                }
                0x95 => {
                    self.u64()?;
                }
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    let g = self.global(module, name)?;
                    self.stack.push(Value::Global(g));
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    let (module, name) = (self.text(&module, "module")?, self.text(&name, "name")?);
                    let g = self.global(&module, &name)?;
                    self.stack.push(Value::Global(g));
                }
                0x94 => {
                    let v = self.top()?.clone();
                    let key = self.memo.len() as u32;
                    self.memo.insert(key, v);
                }
                b'q' | b'r' => {
                    let key = if op == b'q' {
                        self.u8()? as u32
                    } else {
                        self.u32()?
                    };
                    let v = self.top()?.clone();
                    self.memo.insert(key, v);
                }
                b'h' | b'j' => {
                    let key = if op == b'h' {
                        self.u8()? as u32
                    } else {
                        self.u32()?
                    };
                    let v = self
                        .memo
                        .get(&key)
                        .cloned()
                        .ok_or_else(|| self.err(format!("memo {key} not set")))?;
                    self.stack.push(v);
                }
                b'(' => self.stack.push(Value::Mark),
                b'0' => {
                    self.pop()?;
                }
                b')' => self.stack.push(Value::Tuple(Rc::from(Vec::new()))),
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    self.stack.push(Value::Tuple(items.into()));
                }
                b't' => {
                    let items = self.pop_to_mark()?;
                    self.stack.push(Value::Tuple(items.into()));
                }
                b'J' => {
                    let v = self.u32()? as i32;
                    self.stack.push(Value::Int(v as i64));
                }
                b'K' => {
                    let v = self.u8()?;
                    self.stack.push(Value::Int(v as i64));
                }
                b'M' => {
                    let v = self.u16()?;
                    self.stack.push(Value::Int(v as i64));
                }
                0x88 => self.stack.push(Value::Bool(true)),
                0x89 => self.stack.push(Value::Bool(false)),
                b'N' => self.stack.push(Value::None),
                0x8c => {
                    let n = self.u8()? as usize;
                    let v = self.utf8(n)?;
                    self.stack.push(v);
                }
                b'X' => {
                    let n = self.u32()? as usize;
                    let v = self.utf8(n)?;
                    self.stack.push(v);
                }
                0x8d => {
                    let n = self.len64()?;
                    let v = self.utf8(n)?;
                    self.stack.push(v);
                }
                b'C' | b'U' => {
                    let n = self.u8()? as usize;
                    let b = self.take(n)?;
                    self.stack.push(Value::Bytes(b.into()));
                }
                b'B' => {
                    let n = self.u32()? as usize;
                    let b = self.take(n)?;
                    self.stack.push(Value::Bytes(b.into()));
                }
                b'T' => {
                    let n = self.u32()? as i32;
                    if n < 0 {
                        return Err(self.err("negative length"));
                    }
                    let b = self.take(n as usize)?;
                    self.stack.push(Value::Bytes(b.into()));
                }
                0x8e | 0x96 => {
                    let n = self.len64()?;
                    let b = self.take(n)?;
                    self.stack.push(Value::Bytes(b.into()));
                }
                b'R' => {
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let (Value::Global(c), Value::Tuple(args)) = (callable, args) else {
                        return Err(self.err("expected a callable and an argument tuple"));
                    };
                    let v = self.reduce(c, &args)?;
                    self.stack.push(v);
                }
                b'b' => {
                    let state = self.pop()?;
                    let object = self.pop()?;
                    let v = self.build(object, state)?;
                    self.stack.push(v);
                }
                b'.' => {
                    return match self.pop()? {
                        Value::Array(a) => Ok(Rc::unwrap_or_clone(a)),
                        other => Err(self.err(format!(
                            "the pickle holds a {}, not a numpy array",
                            other.kind()
                        ))),
                    };
                }
                _ => return Err(self.err("unsupported opcode")),
            }
        }
    }
}

fn opcode_name(op: u8) -> &'static str {
    match op {
        0x80 => "PROTO",
        0x95 => "FRAME",
        b'c' => "GLOBAL",
        0x93 => "STACK_GLOBAL",
        0x94 => "MEMOIZE",
        b'q' => "BINPUT",
        b'r' => "LONG_BINPUT",
        b'h' => "BINGET",
        b'j' => "LONG_BINGET",
        b'(' => "MARK",
        b'0' => "POP",
        b')' => "EMPTY_TUPLE",
        0x85 => "TUPLE1",
        0x86 => "TUPLE2",
        0x87 => "TUPLE3",
        b't' => "TUPLE",
        b'J' => "BININT",
        b'K' => "BININT1",
        b'M' => "BININT2",
        0x88 => "NEWTRUE",
        0x89 => "NEWFALSE",
        b'N' => "NONE",
        0x8c => "SHORT_BINUNICODE",
        b'X' => "BINUNICODE",
        0x8d => "BINUNICODE8",
        b'C' => "SHORT_BINBYTES",
        b'B' => "BINBYTES",
        0x8e => "BINBYTES8",
        0x96 => "BYTEARRAY8",
        b'U' => "SHORT_BINSTRING",
        b'T' => "BINSTRING",
        b'R' => "REDUCE",
        b'b' => "BUILD",
        b'.' => "STOP",
        b'}' => "EMPTY_DICT (unsupported)",
        b']' => "EMPTY_LIST (unsupported)",
        b'I' => "INT (protocol 0, unsupported)",
        0x8a => "LONG1 (unsupported)",
        0x97 => "NEXT_BUFFER (out-of-band buffers unsupported)",
        _ => "unknown",
    }
}

/// Decodes a pickled numpy array; `path` is only used in errors.
pub fn parse_numpy_pickle(path: &Path, bytes: &[u8]) -> Result<NumpyArray, DataError> {
    let mut m = Machine {
        path,
        data: bytes,
        pos: 0,
        op_offset: 0,
        op_name: "<start>",
        stack: Vec::new(),
        memo: Default::default(),
    };
    m.run()
}

/// Reads a pickled numpy array file.
pub fn read_numpy_pickle(path: &Path) -> Result<NumpyArray, DataError> {
    parse_numpy_pickle(path, &read_bytes(path)?)
}

/// Reads a reference `depthmap<cam>.pkl`: a 2-D numeric numpy array.
/// Non-finite or negative depths are a [`DataError::Invalid`] naming the
/// first bad pixel.
pub fn read_depth_map(path: &Path) -> Result<DepthMap, DataError> {
    depth_map_from_array(path, read_numpy_pickle(path)?)
}

/// Checks and converts a decoded array into a [`DepthMap`].
pub fn depth_map_from_array(path: &Path, array: NumpyArray) -> Result<DepthMap, DataError> {
    let [height, width] = array.shape[..] else {
        return Err(DataError::invalid(
            path,
            "shape",
            format!("expected a 2-D array, found shape {:?}", array.shape),
        ));
    };
    if let Some(i) = array.values.iter().position(|v| !v.is_finite() || *v < 0.0) {
        return Err(DataError::invalid(
            path,
            "depth",
            format!(
                "pixel (row {}, col {}) holds {}",
                i / width.max(1),
                i % width.max(1),
                array.values[i]
            ),
        ));
    }
    let side = |n: usize, what: &str| {
        u32::try_from(n).map_err(|_| {
            DataError::invalid(
                path,
                "shape",
                format!("{what} {n} is too large for a depth map"),
            )
        })
    };
    Ok(DepthMap {
        width: side(width, "width")?,
        height: side(height, "height")?,
        depth: array.values.iter().map(|&v| v as f32).collect(),
    })
}

/// Pickle protocol of the writer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum PickleProtocol {
    /// Protocol 2, exactly as Python 3 writes it (data via
    /// `_codecs.encode(str, 'latin1')`); loads in Python 2 and 3, any numpy.
    #[default]
    V2,
    /// Protocol 4 with raw `BINBYTES` data (Python >= 3.4): compact.
    V4,
}

fn push_int(out: &mut Vec<u8>, v: usize) {
    if v < 256 {
        out.extend([b'K', v as u8]);
    } else if v < 65536 {
        out.push(b'M');
        out.extend((v as u16).to_le_bytes());
    } else {
        out.push(b'J');
        out.extend((v as i32).to_le_bytes());
    }
}

fn push_str(out: &mut Vec<u8>, protocol: PickleProtocol, s: &str) {
    if protocol == PickleProtocol::V4 && s.len() < 256 {
        out.extend([0x8c, s.len() as u8]);
    } else {
        out.push(b'X');
        out.extend((s.len() as u32).to_le_bytes());
    }
    out.extend(s.as_bytes());
}

fn push_global(out: &mut Vec<u8>, protocol: PickleProtocol, module: &str, name: &str) {
    match protocol {
        PickleProtocol::V2 => {
            out.push(b'c');
            out.extend(format!("{module}\n{name}\n").as_bytes());
        }
        PickleProtocol::V4 => {
            push_str(out, protocol, module);
            push_str(out, protocol, name);
            out.push(0x93);
        }
    }
}

fn push_bytes(out: &mut Vec<u8>, protocol: PickleProtocol, bytes: &[u8]) {
    match protocol {
        PickleProtocol::V2 => {
            push_global(out, protocol, "_codecs", "encode");
            let latin1: String = bytes.iter().map(|&b| b as char).collect();
            push_str(out, protocol, &latin1);
            push_str(out, protocol, "latin1");
            out.extend([0x86, b'R']);
        }
        PickleProtocol::V4 => {
            if bytes.len() < 256 {
                out.extend([b'C', bytes.len() as u8]);
            } else if let Ok(n) = u32::try_from(bytes.len()) {
                out.push(b'B');
                out.extend(n.to_le_bytes());
            } else {
                out.push(0x8e);
                out.extend((bytes.len() as u64).to_le_bytes());
            }
            out.extend(bytes);
        }
    }
}

/// Pickles a C-order 2-D `float32` array (`rows x cols`) as `pickle.dump`
/// of a numpy array would, loadable by `pickle.load` in numpy 1.x and 2.x
/// (it names `numpy.core.multiarray._reconstruct`, which numpy 2 keeps for
/// old pickles).
///
/// # Shapes
/// `values`: `[rows * cols]`, row-major.
pub fn numpy_pickle_f32(
    rows: usize,
    cols: usize,
    values: &[f32],
    protocol: PickleProtocol,
) -> Vec<u8> {
    assert_eq!(
        values.len(),
        rows * cols,
        "values: expected rows * cols = {} elements",
        rows * cols
    );
    let mut out = Vec::with_capacity(values.len() * 4 + 256);
    out.extend([
        0x80,
        match protocol {
            PickleProtocol::V2 => 2,
            PickleProtocol::V4 => 4,
        },
    ]);
    push_global(&mut out, protocol, "numpy.core.multiarray", "_reconstruct");
    push_global(&mut out, protocol, "numpy", "ndarray");
    out.extend([b'K', 0, 0x85]);
    push_bytes(&mut out, protocol, b"b");
    out.extend([0x87, b'R']);
    // state: (1, (rows, cols), dtype, False, data)
    out.extend([b'(', b'K', 1]);
    push_int(&mut out, rows);
    push_int(&mut out, cols);
    out.push(0x86);
    push_global(&mut out, protocol, "numpy", "dtype");
    push_str(&mut out, protocol, "f4");
    out.extend([0x89, 0x88, 0x87, b'R']);
    out.extend([b'(', b'K', 3]);
    push_str(&mut out, protocol, "<");
    out.extend([
        b'N', b'N', b'N', b'J', 0xff, 0xff, 0xff, 0xff, b'J', 0xff, 0xff, 0xff, 0xff, b'K', 0,
    ]);
    out.extend([b't', b'b', 0x89]);
    let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    push_bytes(&mut out, protocol, &raw);
    out.extend([b't', b'b', b'.']);
    out
}

/// Writes a depth map as a reference-format `.pkl` (2-D float32 array).
pub fn write_depth_map(
    path: &Path,
    depth: &DepthMap,
    protocol: PickleProtocol,
) -> Result<(), DataError> {
    write_bytes(
        path,
        &numpy_pickle_f32(
            depth.height as usize,
            depth.width as usize,
            &depth.depth,
            protocol,
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writer_output_reads_back_both_protocols() {
        let values: Vec<f32> = (0..300 * 2).map(|i| i as f32 * 0.5 - 7.0).collect();
        for protocol in [PickleProtocol::V2, PickleProtocol::V4] {
            let bytes = numpy_pickle_f32(2, 300, &values, protocol);
            let a = parse_numpy_pickle(Path::new("x.pkl"), &bytes).unwrap();
            assert_eq!(a.shape, vec![2, 300]);
            let back: Vec<f32> = a.values.iter().map(|&v| v as f32).collect();
            assert_eq!(back, values, "{protocol:?}");
        }
    }

    #[test]
    fn truncations_are_errors_with_offsets() {
        let bytes = numpy_pickle_f32(2, 2, &[1.0, 2.0, 3.0, 4.0], PickleProtocol::V4);
        for n in 0..bytes.len() {
            let e = parse_numpy_pickle(Path::new("d.pkl"), &bytes[..n]).unwrap_err();
            assert!(matches!(e, DataError::Binary { .. }), "{e}");
            assert!(e.to_string().starts_with("d.pkl: byte "), "{e}");
        }
    }

    #[test]
    fn unsupported_opcode_is_named() {
        let e = parse_numpy_pickle(Path::new("d.pkl"), b"\x80\x02}.")
            .unwrap_err()
            .to_string();
        assert!(e.contains("byte 2") && e.contains("EMPTY_DICT"), "{e}");
        let e = parse_numpy_pickle(Path::new("d.pkl"), b"\x80\x02cos\nsystem\n.")
            .unwrap_err()
            .to_string();
        assert!(e.contains("os.system"), "{e}");
    }

    #[test]
    fn nan_depth_is_an_error() {
        let bytes = numpy_pickle_f32(2, 2, &[1.0, 2.0, f32::NAN, 4.0], PickleProtocol::V2);
        let a = parse_numpy_pickle(Path::new("d.pkl"), &bytes).unwrap();
        let e = depth_map_from_array(Path::new("d.pkl"), a)
            .unwrap_err()
            .to_string();
        assert!(e.contains("row 1, col 0") && e.contains("NaN"), "{e}");
    }

    #[test]
    fn random_and_mutated_bytes_never_panic() {
        let mut rng = crate::test_rng::Rng::new(11);
        let good = numpy_pickle_f32(3, 2, &[1.0; 6], PickleProtocol::V2);
        for _ in 0..2000 {
            let mut b = good.clone();
            for _ in 0..1 + rng.below(4) {
                let i = rng.below(b.len());
                b[i] = rng.below(256) as u8;
            }
            let _ = parse_numpy_pickle(Path::new("d.pkl"), &b);
            let n = rng.below(64);
            let random: Vec<u8> = (0..n).map(|_| rng.below(256) as u8).collect();
            let _ = parse_numpy_pickle(Path::new("d.pkl"), &random);
        }
    }
}
