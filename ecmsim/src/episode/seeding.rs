//! Seeds of episode starts: one definition for training draws and for evaluation, shared by the
//! server, `ecmsim expert` and every client (which ask the server rather than recompute it).
//! [`mix`] draws the training episodes' seeds (`server::group`, as PROTOCOL.md specifies them)
//! and splits the other seeded streams off one value: the server's and the Rust client's ids
//! (`server`, `client`) and each frame's depth noise (`rgbd::noise`).

/// splitmix64 of `a` combined with `b`: independent streams from one seed.
pub fn mix(a: u64, b: u64) -> u64 {
    let mut z = a ^ b.wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(17);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// FNV-1a of a scene name: evaluation starts follow the scene, not its index in a split.
fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xCBF2_9CE4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01B3)
    })
}

/// The start seed of evaluation episode `k` of scene `scene` under evaluation seed `seed`: the
/// canonical start every evaluation path uses (`ecmsim expert`, the server's `reset` with
/// `episodes`, and through it `illc eval`), whatever the batch layout or the policy.
pub fn eval_start_seed(seed: u64, scene: &str, k: u64) -> u64 {
    mix(mix(seed, name_hash(scene)), k)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eval_seeds_differ_by_scene_episode_and_seed() {
        let a = eval_start_seed(0, "scene-080", 0);
        assert_eq!(a, eval_start_seed(0, "scene-080", 0));
        assert_ne!(a, eval_start_seed(0, "scene-081", 0));
        assert_ne!(a, eval_start_seed(0, "scene-080", 1));
        assert_ne!(a, eval_start_seed(1, "scene-080", 0));
    }
}
