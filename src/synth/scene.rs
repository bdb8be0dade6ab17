//! Procedural rooms as triangle meshes in one world frame (z up, metres).

use crate::geometry::Vec3;
use crate::rng::SplitMix64;

/// Materials of `shaders/synth.wgsl`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum Material {
    Wall = 0,
    WoodFloor = 1,
    Tiles = 2,
    Carpet = 3,
    Poster = 4,
    Books = 5,
    Furniture = 6,
    Ceiling = 7,
    Door = 8,
    Window = 9,
    Fabric = 10,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Vertex {
    pub position: [f32; 3],
    pub material: u32,
    pub normal: [f32; 3],
    pub object: u32,
    pub uv: [f32; 2],
    pub seed: f32,
    pub _pad: f32,
}

/// A point light: position, intensity, colour.
#[derive(Clone, Copy, Debug)]
pub struct Light {
    pub position: Vec3,
    pub intensity: f32,
    pub color: [f32; 3],
}

/// A room: its box in the world and its lights.
#[derive(Clone, Debug)]
pub struct Room {
    pub name: String,
    pub min: Vec3,
    pub max: Vec3,
    pub lights: Vec<Light>,
}

/// Triangles with an object id per surface, plus the rooms.
#[derive(Default, Clone)]
pub struct Scene {
    pub vertices: Vec<Vertex>,
    pub rooms: Vec<Room>,
    /// Object centres on visible surfaces, for tests: (object id, point).
    pub markers: Vec<(u32, Vec3)>,
    next_object: u32,
}

impl Scene {
    pub fn new_object(&mut self) -> u32 {
        self.next_object += 1;
        self.next_object
    }

    /// A rectangle `corner + s * u + t * v`, s, t in [0, 1], uv in metres
    /// (or in [0, 1] when `unit_uv`).
    #[allow(clippy::too_many_arguments)]
    pub fn quad(&mut self, corner: Vec3, u: Vec3, v: Vec3, material: Material, seed: f32, object: u32, unit_uv: bool) {
        let normal = u.cross(&v).normalize();
        let (su, sv) = if unit_uv { (1.0, 1.0) } else { (u.norm() as f32, v.norm() as f32) };
        let at = |s: f32, t: f32| {
            let p = corner + u * s as f64 + v * t as f64;
            Vertex {
                position: [p.x as f32, p.y as f32, p.z as f32],
                material: material as u32,
                normal: [normal.x as f32, normal.y as f32, normal.z as f32],
                object,
                uv: [s * su, t * sv],
                seed,
                _pad: 0.0,
            }
        };
        self.vertices.extend([at(0.0, 0.0), at(1.0, 0.0), at(1.0, 1.0), at(0.0, 0.0), at(1.0, 1.0), at(0.0, 1.0)]);
    }

    /// An axis-aligned box from `min` to `max`; `front` (the -y face's
    /// material) may differ from the rest.
    pub fn cuboid(&mut self, min: Vec3, max: Vec3, material: Material, front: Material, seed: f32) -> u32 {
        let id = self.new_object();
        let d = max - min;
        let (x, y, z) = (Vec3::new(d.x, 0.0, 0.0), Vec3::new(0.0, d.y, 0.0), Vec3::new(0.0, 0.0, d.z));
        self.quad(min, x, z, front, seed, id, front == Material::Books || front == Material::Poster); // -y face
        self.quad(min + y + x, -x, z, material, seed, id, false); // +y
        self.quad(min + y, -y, z, material, seed, id, false); // -x
        self.quad(min + x, y, z, material, seed, id, false); // +x
        self.quad(min + z, x, y, material, seed, id, false); // top
        self.quad(min + y, x, -y, material, seed, id, false); // bottom
        self.markers.push((id, Vec3::new(min.x + d.x / 2.0, min.y, min.z + d.z / 2.0)));
        id
    }

    /// A vertical cylinder of `segments` sides with a top.
    pub fn cylinder(&mut self, base: Vec3, radius: f64, height: f64, material: Material, seed: f32) -> u32 {
        let id = self.new_object();
        let segments = 16;
        for i in 0..segments {
            let a0 = i as f64 / segments as f64 * std::f64::consts::TAU;
            let a1 = (i + 1) as f64 / segments as f64 * std::f64::consts::TAU;
            let p0 = base + Vec3::new(a0.cos(), a0.sin(), 0.0) * radius;
            let p1 = base + Vec3::new(a1.cos(), a1.sin(), 0.0) * radius;
            self.quad(p0, p1 - p0, Vec3::new(0.0, 0.0, height), material, seed, id, false);
            let top = base + Vec3::new(0.0, 0.0, height);
            let c = Vertex { position: [top.x as f32, top.y as f32, top.z as f32], material: material as u32, normal: [0.0, 0.0, 1.0], object: id, uv: [0.0, 0.0], seed, _pad: 0.0 };
            let mut a = c;
            a.position = [p0.x as f32, p0.y as f32, (p0.z + height) as f32];
            a.uv = [radius as f32, 0.0];
            let mut b = c;
            b.position = [p1.x as f32, p1.y as f32, (p1.z + height) as f32];
            b.uv = [0.0, radius as f32];
            self.vertices.extend([c, a, b]);
        }
        id
    }
}

/// Layout choices of one room, drawn from its seed; two rooms with the same
/// layout seed share furniture and textures (perceptual aliasing).
pub fn add_room(scene: &mut Scene, name: &str, origin: Vec3, size: Vec3, room_seed: u64, layout_seed: u64) {
    let mut rng = SplitMix64(room_seed);
    let mut r = move || rng.uniform();
    let (w, d, h) = (size.x, size.y, size.z);
    let o = origin;
    let wall_seed = r() as f32 * 100.0;
    let floor = [Material::WoodFloor, Material::Tiles, Material::Carpet][(r() * 3.0) as usize % 3];
    let id = scene.new_object();
    scene.quad(o, Vec3::new(w, 0.0, 0.0), Vec3::new(0.0, d, 0.0), floor, r() as f32 * 100.0, id, false);
    let id = scene.new_object();
    scene.quad(o + Vec3::new(0.0, d, h), Vec3::new(w, 0.0, 0.0), Vec3::new(0.0, -d, 0.0), Material::Ceiling, 1.0, id, false);
    // Walls, normals inward: (corner, along, inward-facing order).
    let walls = [
        (o, Vec3::new(w, 0.0, 0.0)),
        (o + Vec3::new(w, 0.0, 0.0), Vec3::new(0.0, d, 0.0)),
        (o + Vec3::new(w, d, 0.0), Vec3::new(-w, 0.0, 0.0)),
        (o + Vec3::new(0.0, d, 0.0), Vec3::new(0.0, -d, 0.0)),
    ];
    let up = Vec3::new(0.0, 0.0, h);
    for (i, (corner, along)) in walls.iter().enumerate() {
        let id = scene.new_object();
        scene.quad(*corner, *along, up, Material::Wall, wall_seed + i as f32, id, false);
        scene.markers.push((id, corner + along * 0.5 + up * 0.92));
    }
    // Skirting boards: a dark band along the floor of every wall.
    for (i, (corner, along)) in walls.iter().enumerate() {
        let id = scene.new_object();
        let inward_i = Vec3::z().cross(&along.normalize()) * 0.005;
        scene.quad(corner + inward_i, *along, Vec3::new(0.0, 0.0, 0.1), Material::Furniture, 3.0 + i as f32, id, false);
    }
    // Door on wall 0 and a window on wall 2, 1 cm off the wall.
    let inward = |i: usize| Vec3::z().cross(&walls[i].1.normalize()) * 0.01;
    let door_at = 0.2 + 0.6 * r();
    let id = scene.new_object();
    scene.quad(walls[0].0 + walls[0].1 * door_at + inward(0), walls[0].1.normalize() * 0.9, Vec3::new(0.0, 0.0, 2.05), Material::Door, r() as f32 * 50.0, id, true);
    let win_at = 0.2 + 0.5 * r();
    let id = scene.new_object();
    scene.quad(walls[2].0 + walls[2].1 * win_at + inward(2) + Vec3::new(0.0, 0.0, 0.9), walls[2].1.normalize() * 1.4, Vec3::new(0.0, 0.0, 1.1), Material::Window, 0.0, id, true);

    // Furniture, posters and shelves from the layout seed.
    let mut lrng = SplitMix64(layout_seed);
    let mut l = move || lrng.uniform();
    // Posters on the side walls (the door and the window have the others),
    // 2 cm off the wall so that an overlapping one never z-fights.
    for i in 0..(4 + (l() * 3.0) as usize) {
        let wall = [1, 3][i % 2];
        let (corner, along) = walls[wall];
        let at = 0.1 + 0.7 * (i / 2) as f64 / 3.0 + 0.1 * l();
        let id = scene.new_object();
        let p = corner + along * at + inward(wall) * (2.0 + 0.2 * i as f64) + Vec3::new(0.0, 0.0, 1.2 + 0.4 * l());
        let (pw, ph) = (0.5 + 0.5 * l(), 0.6 + 0.4 * l());
        scene.quad(p, along.normalize() * pw, Vec3::new(0.0, 0.0, ph), Material::Poster, (layout_seed % 997) as f32 + i as f32 * 7.3, id, true);
        scene.markers.push((id, p + along.normalize() * pw * 0.5 + Vec3::new(0.0, 0.0, ph * 0.5)));
    }
    // A bookshelf against the back wall (books on its -y face, facing +y... so mirror it).
    let sx = o.x + 0.3 + (w - 2.0) * l();
    let shelf_depth = 0.35;
    scene.cuboid(Vec3::new(sx, o.y + d - shelf_depth - 0.02, o.z), Vec3::new(sx + 1.2, o.y + d - 0.02, o.z + 2.0), Material::Furniture, Material::Books, l() as f32 * 90.0);
    // A low cabinet against the right wall, a second shelf on the left one.
    let cy = o.y + 0.5 + (d - 2.0) * l();
    scene.cuboid(Vec3::new(o.x + w - 0.5, cy, o.z), Vec3::new(o.x + w - 0.02, cy + 1.4, o.z + 0.8), Material::Furniture, Material::Furniture, l() as f32 * 70.0);
    let sy = o.y + 0.5 + (d - 2.0) * l();
    scene.cuboid(Vec3::new(o.x + 0.02, sy, o.z + 1.0), Vec3::new(o.x + 0.3, sy + 1.1, o.z + 1.9), Material::Furniture, Material::Furniture, l() as f32 * 80.0);
    // Tables and cabinets, a sofa-like block, cylinders (bins, lamps).
    for _ in 0..(2 + (l() * 3.0) as usize) {
        let (bw, bd, bh) = (0.6 + 0.9 * l(), 0.5 + 0.6 * l(), 0.45 + 0.5 * l());
        let x = o.x + 0.4 + (w - bw - 0.8) * l();
        let y = o.y + 0.4 + (d - bd - 1.2) * l();
        let mat = if l() < 0.3 { Material::Fabric } else { Material::Furniture };
        scene.cuboid(Vec3::new(x, y, o.z), Vec3::new(x + bw, y + bd, o.z + bh), mat, mat, l() as f32 * 60.0);
    }
    for _ in 0..(1 + (l() * 2.0) as usize) {
        let base = Vec3::new(o.x + 0.5 + (w - 1.0) * l(), o.y + 0.5 + (d - 1.5) * l(), o.z);
        scene.cylinder(base, 0.12 + 0.15 * l(), 0.4 + 1.2 * l(), Material::Fabric, l() as f32 * 40.0);
    }
    let lights = (0..3)
        .map(|i| Light {
            position: o + Vec3::new(w * (0.25 + 0.25 * i as f64), d * (0.3 + 0.4 * r()), h - 0.3),
            intensity: (1.2 + 1.0 * r()) as f32,
            color: [1.0, 0.92 + 0.08 * r() as f32, 0.8 + 0.2 * r() as f32],
        })
        .collect();
    scene.rooms.push(Room { name: name.to_string(), min: o, max: o + size, lights });
}

/// The default building: `rooms` rooms side by side along x, 1 m of wall
/// between them; room 1 repeats room 0's furniture and posters.
pub fn building(rooms: usize, seed: u64) -> Scene {
    let mut scene = Scene::default();
    let mut rng = SplitMix64(seed);
    let mut x = 0.0;
    for i in 0..rooms {
        let mut r = || rng.uniform();
        let size = Vec3::new(4.5 + 2.5 * r(), 4.0 + 2.0 * r(), 2.6 + 0.4 * r());
        let room_seed = seed.wrapping_mul(1000).wrapping_add(i as u64);
        // Room 1 takes room 0's layout: the same furniture and posters.
        let layout_seed = seed.wrapping_mul(1000).wrapping_add(if i == 1 { 0 } else { i as u64 }) ^ 0xABCDEF;
        add_room(&mut scene, &format!("room{i}"), Vec3::new(x, 0.0, 0.0), size, room_seed, layout_seed);
        x += size.x + 1.0;
    }
    scene
}
