//! The CPU renderer: projection onto hand-computed pixels, occlusion, the fill rule, culling
//! that never changes a pixel, batching, and no holes on tissue at the closest working distance.

use std::sync::Arc;

use ecmsim::camera::Intrinsics;
use ecmsim::generate::{CLOSEST_WORKING_DISTANCE_MM, GenerateConfig, generate_scene};
use ecmsim::points::{PointCloud, unpack_rgb};
use ecmsim::pose::{Pose, look_at};
use ecmsim::render::cpu::{TRASH_SLOTS, filled_key, key_depth, resolve, splat, zbuf_len};
use ecmsim::render::{
    CpuRenderer, Detail, EMPTY_KEY, RenderError, Renderer, RgbdBatch, View, ViewParams, parity,
};
use nalgebra::Vector3;

const W: u32 = 160;
const H: u32 = 128;

fn cam() -> Intrinsics {
    Intrinsics {
        fx: 100.0,
        fy: 100.0,
        cx: 80.0,
        cy: 64.0,
        width: W,
        height: H,
    }
}

fn view(scene: usize, pose: Pose) -> View {
    View {
        scene,
        world_from_camera: pose,
        intrinsics: cam(),
        near: 1.0,
        far: 300.0,
    }
}

fn render(clouds: &[PointCloud], views: &[View]) -> RgbdBatch {
    let mut r = CpuRenderer::new(W, H);
    for c in clouds {
        r.add_scene(Arc::new(c.clone())).unwrap();
    }
    let mut out = RgbdBatch::default();
    r.render(views, &mut out).unwrap();
    out
}

fn px(b: &RgbdBatch, f: usize, x: usize, y: usize) -> ([u8; 3], f32) {
    let o = y * W as usize + x;
    let rgb = b.rgb_frame(f);
    ([rgb[3 * o], rgb[3 * o + 1], rgb[3 * o + 2]], b.depth_frame(f)[o])
}

#[test]
fn known_points_land_on_hand_computed_pixels() {
    // Identity pose: camera frame = world frame. (10, -5, 50) → u = 100·10/50 + 80 = 100,
    // v = 100·(−5)/50 + 64 = 54.
    let cloud = PointCloud::new(&[[10.0, -5.0, 50.0]], &[[9, 99, 199]]);
    let b = render(std::slice::from_ref(&cloud), &[view(0, Pose::identity())]);
    assert_eq!(px(&b, 0, 100, 54), ([9, 99, 199], 50.0));
    // The fill rule spreads a lone point over its 5×5 neighbourhood (nothing else is near), and
    // no further.
    assert_eq!(px(&b, 0, 101, 55).1, 50.0);
    assert_eq!(px(&b, 0, 98, 52).1, 50.0);
    assert_eq!(px(&b, 0, 103, 54), ([0, 0, 0], 0.0));
    assert_eq!(b.depth.iter().filter(|&&d| d > 0.0).count(), 25);

    // Looking down from (0, 0, 100): image x = world x, image y = world −y, depth = 100 − z.
    // World (10, 5, 0) → camera (10, −5, 100) → u = 90, v = 59.
    let down = look_at(&Vector3::new(0.0, 0.0, 100.0), &Vector3::zeros(), &Vector3::y());
    let cloud = PointCloud::new(&[[10.0, 5.0, 0.0]], &[[1, 2, 3]]);
    let b = render(&[cloud], &[view(0, down)]);
    assert_eq!(px(&b, 0, 90, 59), ([1, 2, 3], 100.0));

    // Pixel boundaries: u = 100.49 rounds to pixel 100, u = 59.49 to pixel 59.
    let cloud = PointCloud::new(
        &[[10.245, 0.0, 50.0], [-10.255, 0.0, 50.0]],
        &[[1, 1, 1], [2, 2, 2]],
    );
    let mut z = vec![EMPTY_KEY; zbuf_len(W, H)];
    splat(&cloud, &ViewParams::new(&view(0, Pose::identity())), &mut z);
    // Z-buffer pixel (x + 2, y + 2) holds image pixel (x, y): the guard band is two pixels.
    let zw = W as usize + 4;
    let hits: Vec<usize> = (0..z.len() - TRASH_SLOTS)
        .filter(|&i| z[i] != EMPTY_KEY)
        .collect();
    assert_eq!(hits, vec![66 * zw + 61, 66 * zw + 102]);

    // A point just outside the image (u = −0.7, in the guard band) still fills the border pixels.
    let cloud = PointCloud::new(&[[-40.35, 0.0, 50.0]], &[[5, 6, 7]]);
    let b = render(&[cloud], &[view(0, Pose::identity())]);
    assert_eq!(px(&b, 0, 0, 64), ([5, 6, 7], 50.0));
    assert_eq!(b.depth.iter().filter(|&&d| d > 0.0).count(), 2 * 5);
}

#[test]
fn nearest_point_wins_and_clipping_planes_hold() {
    let pts = [
        [0.0, 0.0, 80.0],
        [0.0, 0.0, 40.0],
        [0.0, 0.0, 60.0],
        [0.0, 0.0, 0.5],
        [0.0, 0.0, 400.0],
    ];
    let cols = [[1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0], [5, 0, 0]];
    let b = render(&[PointCloud::new(&pts, &cols)], &[view(0, Pose::identity())]);
    assert_eq!(px(&b, 0, 80, 64), ([2, 0, 0], 40.0));
    // Behind the near plane (0.5 < 1) and beyond the far plane (400 > 300): not drawn anywhere.
    assert!(b.rgb.chunks(3).all(|c| c[0] != 4 && c[0] != 5));
}

#[test]
fn fill_rule_closes_see_through_gaps_but_keeps_nearby_depths() {
    // A ring of near points (depth 50) around one far point (depth 80) seen through the gap.
    let mut pts = Vec::new();
    let mut cols = Vec::new();
    for dy in -1..=1 {
        for dx in -1..=1 {
            let far = dx == 0 && dy == 0;
            let z = if far { 80.0 } else { 50.0 };
            // Pixel (80 + dx, 64 + dy) at depth z.
            pts.push([dx as f32 * z / 100.0, dy as f32 * z / 100.0, z]);
            cols.push(if far { [200, 0, 0] } else { [0, 200, 0] });
        }
    }
    let b = render(&[PointCloud::new(&pts, &cols)], &[view(0, Pose::identity())]);
    assert_eq!(px(&b, 0, 80, 64), ([0, 200, 0], 50.0), "the far point is hidden");

    // A neighbour only 2 % nearer does not replace a pixel's own point.
    let pts = [[0.0, 0.0, 51.0], [0.5, 0.0, 50.0]];
    let b = render(
        &[PointCloud::new(&pts, &[[7, 7, 7], [9, 9, 9]])],
        &[view(0, Pose::identity())],
    );
    assert_eq!(px(&b, 0, 80, 64), ([7, 7, 7], 51.0));
    assert_eq!(px(&b, 0, 81, 64), ([9, 9, 9], 50.0));
}

fn scene(i: usize) -> (PointCloud, ecmsim::generate::GeneratedScene) {
    let g = generate_scene(&GenerateConfig::default(), i);
    (PointCloud::new(&g.points.positions, &g.points.colors), g)
}

/// Reference splat without culling, blocks or tricks (z-buffer with its guard band).
fn reference_zbuf(cloud: &PointCloud, p: &ViewParams) -> Vec<u64> {
    let zw = p.width as usize;
    let mut z = vec![EMPTY_KEY; zbuf_len(W, H) - TRASH_SLOTS];
    for i in 0..cloud.len() {
        let [x, y, zz] = cloud.position(i);
        let [r0, r1, r2] = p.rows;
        let w = r2[0] * x + r2[1] * y + r2[2] * zz + r2[3];
        let u = (r0[0] * x + r0[1] * y + r0[2] * zz + r0[3]) / w;
        let v = (r1[0] * x + r1[1] * y + r1[2] * zz + r1[3]) / w;
        if w >= p.near && w <= p.far && u >= 0.0 && u < p.width && v >= 0.0 && v < p.height {
            let o = v as usize * zw + u as usize;
            z[o] = z[o].min((w.to_bits() as u64) << 32 | i as u64);
        }
    }
    z
}

#[test]
fn culling_and_blocking_never_change_a_pixel() {
    for s in 0..3 {
        let (cloud, g) = scene(s);
        let end = *g.trajectory.endpoint();
        let poses = [
            end,
            g.trajectory.poses[0],
            // Looking at the field edge and beyond, where culling removes most chunks.
            end * nalgebra::Isometry3::rotation(Vector3::new(0.0, 0.6, 0.0)),
            end * nalgebra::Isometry3::translation(30.0, -20.0, 5.0),
        ];
        for pose in poses {
            let p = ViewParams::new(&view(0, pose));
            let mut z = vec![EMPTY_KEY; zbuf_len(W, H)];
            splat(&cloud, &p, &mut z);
            assert_eq!(
                &z[..z.len() - TRASH_SLOTS],
                &reference_zbuf(&cloud, &p)[..],
                "scene {s}"
            );
            // resolve() is the separable form of the reference filled_key().
            let (mut rgb, mut depth) = (vec![0u8; (W * H * 3) as usize], vec![0f32; (W * H) as usize]);
            resolve(
                &cloud,
                &z,
                W as usize,
                H as usize,
                &mut Vec::new(),
                &mut rgb,
                &mut depth,
            );
            for y in 0..H as usize {
                for x in 0..W as usize {
                    let k = filled_key(&z, W as usize, x, y);
                    let want = if k == EMPTY_KEY { 0.0 } else { key_depth(k) };
                    let i = y * W as usize + x;
                    assert_eq!(depth[i], want, "({x},{y})");
                    let colour = if k == EMPTY_KEY {
                        [0; 3]
                    } else {
                        unpack_rgb(cloud.colors()[(k & 0xffff_ffff) as usize])
                    };
                    assert_eq!(rgb[3 * i..3 * i + 3], colour, "({x},{y})");
                }
            }
        }
    }
}

#[test]
fn batches_equal_single_renders_and_mix_scenes() {
    let (a, ga) = scene(0);
    let (b, gb) = scene(1);
    let views = [
        view(0, *ga.trajectory.endpoint()),
        view(1, *gb.trajectory.endpoint()),
        view(0, ga.trajectory.poses[0]),
    ];
    let batch = render(&[a.clone(), b.clone()], &views);
    for (f, v) in views.iter().enumerate() {
        let single = render(&[a.clone(), b.clone()], &[*v]);
        assert_eq!(batch.rgb_frame(f), single.rgb_frame(0));
        assert_eq!(batch.depth_frame(f), single.depth_frame(0));
    }
    assert_ne!(batch.rgb_frame(0), batch.rgb_frame(1));
}

#[test]
fn render_inspect_sees_every_finished_frame_once() {
    // The CPU backend inspects each frame on the thread that drew it; what it sees must be the
    // frame as returned, once per frame, on the CPU backend and through the trait's default.
    struct Plain(CpuRenderer);
    impl Renderer for Plain {
        fn name(&self) -> String {
            "plain".into()
        }
        fn size(&self) -> (u32, u32) {
            self.0.size()
        }
        fn add_scene(&mut self, c: Arc<PointCloud>) -> Result<usize, RenderError> {
            self.0.add_scene(c)
        }
        fn render(&mut self, v: &[View], out: &mut RgbdBatch) -> Result<(), RenderError> {
            self.0.render(v, out)
        }
    }
    let (a, ga) = scene(0);
    let poses = &ga.trajectory.poses;
    let views: Vec<View> = (0..7)
        .map(|i| view(0, poses[i * (poses.len() - 1) / 6]))
        .collect();
    let want = render(std::slice::from_ref(&a), &views);
    let mut cpu = CpuRenderer::new(W, H);
    cpu.add_scene(Arc::new(a.clone())).unwrap();
    let mut plain = Plain(CpuRenderer::new(W, H));
    plain.add_scene(Arc::new(a)).unwrap();
    for r in [&mut cpu as &mut dyn Renderer, &mut plain] {
        let seen: Vec<std::sync::Mutex<Vec<Vec<f32>>>> = views.iter().map(|_| Default::default()).collect();
        let mut out = RgbdBatch::default();
        r.render_inspect(&views, &mut out, &|k, depth| {
            seen[k].lock().unwrap().push(depth.to_vec());
        })
        .unwrap();
        assert_eq!(out, want, "{}", r.name());
        for (k, s) in seen.iter().enumerate() {
            assert_eq!(
                *s.lock().unwrap(),
                vec![want.depth_frame(k).to_vec()],
                "{} frame {k}",
                r.name()
            );
        }
    }
}

#[test]
fn unknown_scene_and_bad_views_are_errors() {
    let mut r = CpuRenderer::new(W, H);
    r.add_scene(Arc::new(PointCloud::new(&[[0.0, 0.0, 50.0]], &[[1, 1, 1]])))
        .unwrap();
    let mut out = RgbdBatch::default();
    let e = r.render(&[view(3, Pose::identity())], &mut out).unwrap_err();
    let mut v = view(0, Pose::identity());
    v.intrinsics = v.intrinsics.scaled_to(320, 256);
    let size = r.render(&[v], &mut out).unwrap_err();
    assert!(
        matches!(size, RenderError::BadView { view: 0, .. }) && size.to_string().contains("320x256"),
        "{size}"
    );
    assert!(
        matches!(
            e,
            RenderError::UnknownScene {
                slot: 3,
                count: 1,
                ..
            }
        ),
        "{e}"
    );
    let mut v = view(0, Pose::identity());
    v.world_from_camera.translation.vector.x = f64::NAN;
    assert!(matches!(
        r.render(&[v], &mut out),
        Err(RenderError::BadView { .. })
    ));
    let mut v = view(0, Pose::identity());
    v.far = 0.5;
    assert!(matches!(
        r.render(&[v], &mut out),
        Err(RenderError::BadView { .. })
    ));
}

#[test]
fn no_holes_on_tissue_at_the_closest_working_distance() {
    // Tissue alone (instruments can come much closer than the tissue, and an episode ends with a
    // collision long before they fill the view), benchmark intrinsics at the policy's 160×128,
    // seen from the closest working distance straight down and tilted like the expert view.
    for s in 0..6 {
        let g = generate_scene(&GenerateConfig::default(), s);
        let t = g.first_tissue_point;
        let cloud = PointCloud::new(&g.points.positions[t..], &g.points.colors[t..]);
        let k = g.meta.intrinsics.scaled_to(W, H);
        let mut views = Vec::new();
        for (tilt, x, y) in [
            (0.0f64, 0.0, 0.0),
            (20.0, 5.0, -5.0),
            (-15.0, -8.0, 6.0),
            (25.0, 12.0, 10.0),
        ] {
            let target = Vector3::new(x, y, g.tissue_height(x, y));
            let dir = Vector3::new(0.0, -tilt.to_radians().sin(), tilt.to_radians().cos());
            let eye = target + dir * CLOSEST_WORKING_DISTANCE_MM;
            let pose = look_at(&eye, &target, &Vector3::y());
            views.push(View {
                scene: 0,
                world_from_camera: pose,
                intrinsics: k,
                near: 1.0,
                far: 250.0,
            });
        }
        let b = render(&[cloud], &views);
        for f in 0..views.len() {
            let holes: Vec<usize> = (0..(W * H) as usize)
                .filter(|&i| b.depth_frame(f)[i] == 0.0)
                .collect();
            assert!(
                holes.is_empty(),
                "scene {s} view {f}: {} empty pixels, first at {:?}",
                holes.len(),
                holes.first().map(|i| (i % W as usize, i / W as usize))
            );
        }
    }
}

#[test]
fn the_expert_view_is_covered() {
    // Instruments included, at the working distance: (almost) every pixel sees something. The v2
    // goal's axis is perpendicular to the tissue around the tips, so a goal view can look over
    // a slope at the far tissue at a grazing angle, where a few pixels stay empty (scene 2: 40
    // of 20 480).
    for s in 0..6 {
        let (cloud, g) = scene(s);
        let v = View {
            scene: 0,
            world_from_camera: *g.trajectory.endpoint(),
            intrinsics: g.meta.intrinsics.scaled_to(W, H),
            near: 1.0,
            far: 250.0,
        };
        let b = render(&[cloud], &[v]);
        let empty = b.depth.iter().filter(|&&d| d == 0.0).count();
        assert!(empty * 200 <= b.depth.len(), "scene {s}: {empty} empty pixels");
    }
}

fn render_at(clouds: &[PointCloud], views: &[View], detail: Detail) -> RgbdBatch {
    let mut r = CpuRenderer::with_detail(W, H, detail);
    for c in clouds {
        r.add_scene(Arc::new(c.clone())).unwrap();
    }
    let mut out = RgbdBatch::default();
    r.render(views, &mut out).unwrap();
    out
}

#[test]
fn lod_stays_within_its_bounds_of_the_exact_render() {
    // Generated scenes, instruments included, from the start, the middle and the end of the
    // expert path at 160×128: median depth error, valid-pixel agreement and PSNR within
    // `render::parity`'s LOD bounds, and fewer points drawn than exact.
    let mut views = Vec::new();
    let mut clouds = Vec::new();
    for s in 0..4 {
        let (cloud, g) = scene(s);
        let poses = &g.trajectory.poses;
        for pose in [poses[0], poses[poses.len() / 2], *g.trajectory.endpoint()] {
            views.push(View {
                scene: s,
                world_from_camera: pose,
                intrinsics: g.meta.intrinsics.scaled_to(W, H),
                near: 1.0,
                far: 250.0,
            });
        }
        clouds.push(cloud);
    }
    let exact = render_at(&clouds, &views, Detail::Exact);
    let lod = render_at(&clouds, &views, Detail::Lod);
    let q = parity::quality(&exact, &lod);
    eprintln!("lod against exact: {q:?}");
    assert!(q.ok(), "{q:?}");
    assert!(q.psnr_db.is_finite(), "LOD drew every point: {q:?}");
}

#[test]
fn lod_on_degenerate_clouds_is_the_exact_render() {
    // All points in one spot: every chunk is one pixel, thinned to the cap, and the point the
    // exact render shows (the lowest index at the nearest depth) is the first of its chunk,
    // which every stride keeps. A single point is drawn as it is.
    let same = PointCloud::new(&vec![[1.0, 2.0, 50.0]; 3000], &vec![[7, 8, 9]; 3000]);
    let one = PointCloud::new(&[[-3.0, 1.0, 40.0]], &[[1, 2, 3]]);
    let clouds = [same, one];
    let views = [view(0, Pose::identity()), view(1, Pose::identity())];
    let exact = render_at(&clouds, &views, Detail::Exact);
    assert_eq!(render_at(&clouds, &views, Detail::Lod), exact);
    assert!(exact.depth_frame(0).contains(&50.0) && exact.depth_frame(1).contains(&40.0));
}
