//! NumPy `.npy` through the `npyz` crate: any numeric dtype (float16/32/64,
//! signed and unsigned integers, bool) in either byte order and in C or
//! Fortran order is read, as f32 in C order; arrays are written as
//! little-endian float32 (or uint8), C order, atomically.

use super::atomic::write_atomically;
use crate::error::{Error, Result};
use npyz::{NpyFile, Order, WriterBuilder};
use std::path::Path;

/// The bytes of a float32 array of `shape` (C order).
pub fn encode_f32(data: &[f32], shape: &[usize]) -> Result<Vec<u8>> {
    encode(data, shape)
}

/// The bytes of a uint8 array of `shape` (C order).
pub fn encode_u8(data: &[u8], shape: &[usize]) -> Result<Vec<u8>> {
    encode(data, shape)
}

fn encode<T: npyz::Serialize + npyz::AutoSerialize + Copy>(data: &[T], shape: &[usize]) -> Result<Vec<u8>> {
    let count: usize = shape.iter().product();
    if data.len() != count {
        return Err(Error::Invalid(format!("{} values do not fill an array of shape {shape:?}", data.len())));
    }
    let dims: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    let mut out = Vec::with_capacity(128 + std::mem::size_of_val(data));
    let mut writer = npyz::WriteOptions::new().default_dtype().shape(&dims).writer(&mut out).begin_nd().map_err(io_invalid)?;
    writer.extend(data.iter().copied()).map_err(io_invalid)?;
    writer.finish().map_err(io_invalid)?;
    Ok(out)
}

fn io_invalid(e: std::io::Error) -> Error {
    Error::Invalid(format!(".npy encoding: {e}"))
}

/// Writes a float32 array atomically.
pub fn write_f32(path: &Path, data: &[f32], shape: &[usize]) -> Result<()> {
    let bytes = encode_f32(data, shape)?;
    write_atomically(path, |out| out.write_all(&bytes))
}

/// Writes a uint8 array atomically.
pub fn write_u8(path: &Path, data: &[u8], shape: &[usize]) -> Result<()> {
    let bytes = encode_u8(data, shape)?;
    write_atomically(path, |out| out.write_all(&bytes))
}

/// Reads an `.npy` of any numeric dtype as f32, C order; returns data and
/// shape. Errors name the file.
pub fn read_f32(path: &Path) -> Result<(Vec<f32>, Vec<usize>)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode_f32(&bytes).map_err(|reason| Error::Invalid(format!("{}: {reason}", path.display())))
}

/// As [`read_f32`], from bytes in memory.
pub fn decode_f32(bytes: &[u8]) -> std::result::Result<(Vec<f32>, Vec<usize>), String> {
    let file = NpyFile::new(bytes).map_err(|e| format!("not a readable .npy file ({e})"))?;
    let shape: Vec<usize> = file.shape().iter().map(|&d| usize::try_from(d).map_err(|_| format!("dimension {d} is too large"))).collect::<std::result::Result<_, _>>()?;
    let count = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d)).ok_or_else(|| format!("shape {shape:?} is too large"))?;
    // The data must be there before anything is allocated for it.
    let item = file.dtype().num_bytes().unwrap_or(1).max(1);
    if count.checked_mul(item).is_none_or(|need| need > bytes.len()) {
        return Err(format!("shape {shape:?} needs {count} values of {item} bytes; the file holds {} bytes", bytes.len()));
    }
    let fortran = file.order() == Order::Fortran;
    let values = values_as_f32(file)?;
    if values.len() != count {
        return Err(format!("holds {} values, shape {shape:?} needs {count}", values.len()));
    }
    Ok((if fortran { fortran_to_c(&values, &shape) } else { values }, shape))
}

/// The values in file order, converted to f32 (f64 and 64-bit integers
/// rounded to nearest).
fn values_as_f32(file: NpyFile<&[u8]>) -> std::result::Result<Vec<f32>, String> {
    macro_rules! try_as {
        ($file:expr, $t:ty, $conv:expr) => {
            match $file.try_data::<$t>() {
                Ok(reader) => {
                    return reader.map(|v| v.map($conv)).collect::<std::io::Result<Vec<f32>>>().map_err(|e| format!("truncated or unreadable data ({e})"))
                }
                Err(file) => file,
            }
        };
    }
    let file = try_as!(file, f32, |v| v);
    let file = try_as!(file, f64, |v| v as f32);
    let file = try_as!(file, half::f16, |v| v.to_f32());
    let file = try_as!(file, i8, |v| v as f32);
    let file = try_as!(file, i16, |v| v as f32);
    let file = try_as!(file, i32, |v| v as f32);
    let file = try_as!(file, i64, |v| v as f32);
    let file = try_as!(file, u8, |v| v as f32);
    let file = try_as!(file, u16, |v| v as f32);
    let file = try_as!(file, u32, |v| v as f32);
    let file = try_as!(file, u64, |v| v as f32);
    let file = try_as!(file, bool, |v| v as u8 as f32);
    Err(format!("dtype {} is not a numeric array", file.dtype().descr()))
}

/// Column-major values of `shape` in row-major order.
fn fortran_to_c(values: &[f32], shape: &[usize]) -> Vec<f32> {
    let mut out = vec![0.0; values.len()];
    let mut index = vec![0usize; shape.len()];
    for slot in out.iter_mut() {
        // `index` is the C-order multi-index of `slot`; its Fortran offset:
        let (mut f, mut stride) = (0, 1);
        for (i, &d) in index.iter().zip(shape) {
            f += i * stride;
            stride *= d;
        }
        *slot = values[f];
        for axis in (0..shape.len()).rev() {
            index[axis] += 1;
            if index[axis] < shape[axis] {
                break;
            }
            index[axis] = 0;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let data: Vec<f32> = (0..6).map(|i| i as f32 * 0.5).collect();
        let bytes = encode_f32(&data, &[2, 3]).unwrap();
        assert_eq!(decode_f32(&bytes).unwrap(), (data, vec![2, 3]));
    }

    #[test]
    fn rejects_truncated_data() {
        let mut bytes = encode_f32(&[1.0, 2.0], &[2]).unwrap();
        bytes.pop();
        assert!(decode_f32(&bytes).is_err());
    }

    #[test]
    fn fortran_order_becomes_c_order() {
        // [[0, 1, 2], [3, 4, 5]] stored column by column.
        assert_eq!(fortran_to_c(&[0.0, 3.0, 1.0, 4.0, 2.0, 5.0], &[2, 3]), [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    }
}
