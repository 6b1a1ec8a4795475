//! Copying storage buffers back to the host.

use crate::error::{Error, Result};

/// Copies `size` bytes from `src` (which needs `COPY_SRC`) into a fresh `Vec<f32>`, waiting for
/// the GPU. One staging buffer per call; batch renders keep calls few.
pub fn read_f32(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    src: &wgpu::Buffer,
    size: u64,
) -> Result<Vec<f32>> {
    let staging = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("lfdrr readback"),
        size,
        usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
        mapped_at_creation: false,
    });
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
        label: Some("lfdrr readback"),
    });
    enc.copy_buffer_to_buffer(src, 0, &staging, 0, size);
    queue.submit([enc.finish()]);
    map_and_read(device, &staging, size)
}

/// Maps an already-filled `MAP_READ` buffer and copies it out.
pub fn map_and_read(device: &wgpu::Device, staging: &wgpu::Buffer, size: u64) -> Result<Vec<f32>> {
    let slice = staging.slice(..size);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| Error::Gpu(format!("poll failed: {e}")))?;
    rx.recv()
        .map_err(|_| Error::Gpu("map callback dropped".into()))?
        .map_err(|e| Error::Gpu(format!("buffer map failed: {e}")))?;
    let data = slice
        .get_mapped_range()
        .map_err(|e| Error::Gpu(format!("mapped range: {e}")))?;
    let out: Vec<f32> = bytemuck::cast_slice(&data).to_vec();
    drop(data);
    staging.unmap();
    Ok(out)
}
