//! Tensor device selection (`--device cpu|cuda|cuda:N|auto`).

use tch::Device;

/// Parse a device name; `auto` is CUDA when available, else CPU.
pub fn parse_device(s: &str) -> Result<Device, String> {
    match s {
        "cpu" => Ok(Device::Cpu),
        "auto" => Ok(Device::cuda_if_available()),
        "cuda" => cuda(0),
        _ => match s.strip_prefix("cuda:").map(str::parse::<usize>) {
            Some(Ok(i)) => cuda(i),
            _ => Err(format!(
                "unknown device '{s}': expected cpu, cuda, cuda:N or auto"
            )),
        },
    }
}

fn cuda(i: usize) -> Result<Device, String> {
    if tch::Cuda::is_available() && i < tch::Cuda::device_count() as usize {
        Ok(Device::Cuda(i))
    } else {
        Err(format!(
            "device cuda:{i} requested but CUDA is not available here (libtorch sees {} GPUs)",
            tch::Cuda::device_count()
        ))
    }
}
