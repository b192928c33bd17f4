//! Owns the device copies of training targets (images and confidence maps) that the
//! on-device loss reads, so a target crosses to the GPU once and not once per step.
//!
//! Entries are keyed by the identity of the host `Arc<ImageF32>` the pool shares. Each
//! entry keeps a `Weak` to it: while the entry exists its allocation cannot be reused
//! by another image (a `Weak` keeps the allocation, not the pixels), so a key never
//! names two images; an entry whose image the pool dropped is dead and goes first. The
//! cache holds at most `budget` bytes, evicting the least recently used entries.

use super::context::{GpuContext, GpuError};
use crate::img::ImageF32;
use std::collections::HashMap;
use std::sync::{Arc, Weak};

/// Default device bytes for cached targets (1 GiB: a 10-frame window of two locations'
/// 120 views at 128² is ~0.16 GiB).
pub(super) const DEFAULT_TARGET_BUDGET: u64 = 1 << 30;

struct Entry {
    image: Weak<ImageF32>,
    buffer: wgpu::Buffer,
    bytes: u64,
    last_used: u64,
}

/// Device copies of host images, by identity, within a byte budget.
pub(super) struct TargetCache {
    entries: HashMap<usize, Entry>,
    budget: u64,
    held: u64,
    clock: u64,
}

impl TargetCache {
    pub fn new(budget: u64) -> Self {
        Self {
            entries: HashMap::new(),
            budget,
            held: 0,
            clock: 0,
        }
    }

    /// Bytes held on the device.
    #[cfg(test)]
    pub fn held(&self) -> u64 {
        self.held
    }

    /// Whether `image` is cached (a hit of `get`).
    pub fn contains(&self, image: &Arc<ImageF32>) -> bool {
        self.entries
            .get(&(Arc::as_ptr(image) as usize))
            .and_then(|e| e.image.upgrade())
            .is_some_and(|i| Arc::ptr_eq(&i, image))
    }

    /// The device copy of `image` (its samples as f32) and the bytes uploaded for it
    /// (0 on a hit).
    pub fn get(
        &mut self,
        ctx: &GpuContext,
        image: &Arc<ImageF32>,
    ) -> Result<(wgpu::Buffer, u64), GpuError> {
        self.clock += 1;
        let key = Arc::as_ptr(image) as usize;
        if let Some(e) = self.entries.get_mut(&key) {
            if e.image.upgrade().is_some_and(|i| Arc::ptr_eq(&i, image)) {
                e.last_used = self.clock;
                return Ok((e.buffer.clone(), 0));
            }
        }
        let bytes = (image.data.len() as u64 * 4).max(16).next_multiple_of(16);
        if bytes > ctx.max_binding() {
            return Err(GpuError::TooLarge {
                what: "training target".into(),
                bytes,
                limit: ctx.max_binding(),
            });
        }
        self.make_room(bytes);
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("training target"),
            size: bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        ctx.queue
            .write_buffer(&buffer, 0, bytemuck::cast_slice(&image.data));
        self.held += bytes;
        if let Some(old) = self.entries.insert(
            key,
            Entry {
                image: Arc::downgrade(image),
                buffer: buffer.clone(),
                bytes,
                last_used: self.clock,
            },
        ) {
            self.held -= old.bytes;
        }
        Ok((buffer, image.data.len() as u64 * 4))
    }

    /// Drops dead entries, then the least recently used ones, until `bytes` more fit.
    fn make_room(&mut self, bytes: u64) {
        let before = self.entries.len();
        self.entries.retain(|_, e| e.image.strong_count() > 0);
        if self.entries.len() != before {
            self.held = self.entries.values().map(|e| e.bytes).sum();
        }
        while self.held + bytes > self.budget {
            let Some((&key, _)) = self.entries.iter().min_by_key(|(_, e)| e.last_used) else {
                break;
            };
            if let Some(e) = self.entries.remove(&key) {
                self.held -= e.bytes;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Hits upload nothing, a dropped image's entry goes first, the budget holds (least
    /// recently used out), and a new image at a reused address is never a stale hit.
    #[test]
    fn the_target_cache_keys_by_identity_within_its_budget() {
        let Some(ctx) = crate::gpu::tests::gpu(false) else {
            return;
        };
        let img = |v: f32| Arc::new(ImageF32::from_vec(8, 8, 1, vec![v; 64]).expect("image"));
        let mut cache = TargetCache::new(3 * 256);
        let (a, b, c) = (img(0.1), img(0.2), img(0.3));
        assert_eq!(cache.get(&ctx, &a).expect("a").1, 256);
        assert_eq!(cache.get(&ctx, &a).expect("a again").1, 0, "a hit");
        cache.get(&ctx, &b).expect("b");
        cache.get(&ctx, &c).expect("c");
        assert_eq!(cache.held(), 3 * 256);
        drop(b);
        let d = img(0.4);
        cache.get(&ctx, &d).expect("d");
        assert!(
            cache.contains(&a) && cache.contains(&c) && cache.contains(&d),
            "b went, not a"
        );
        cache.get(&ctx, &a).expect("a used last");
        let e = img(0.5);
        cache.get(&ctx, &e).expect("e");
        assert!(!cache.contains(&c), "least recently used out");
        assert!(cache.contains(&a) && cache.contains(&d) && cache.contains(&e));
        assert!(cache.held() <= 3 * 256);
        // every new Arc is a miss, whatever address it gets
        for k in 0..20 {
            let f = img(k as f32 / 20.0);
            assert!(!cache.contains(&f));
            assert_eq!(cache.get(&ctx, &f).expect("f").1, 256, "fresh image {k}");
        }
    }
}
