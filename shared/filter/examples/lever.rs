//! Scratch analysis: how much of the true free acceleration a rigid lever arm explains.
use std::io::BufRead;
fn read(path: &str) -> Vec<Vec<f64>> {
    let f = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    f.lines().skip(1).map(|l| l.unwrap().split(',').map(|v| v.parse().unwrap()).collect()).collect()
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn main() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/sim");
    let g0 = 9.80665;
    for n in std::env::args().skip(1) {
        let rec = read(&format!("{dir}/{n}.csv"));
        let tr = read(&format!("{dir}/{n}.truth.csv"));
        let dt = 0.01;
        let len = rec.len();
        let h: Vec<[f64; 3]> = tr.iter().map(|t| [g0 * t[1], g0 * t[2], g0 * t[3]]).collect();
        // smooth h a little (5-point), then differentiate
        let mut hs = h.clone();
        for i in 2..len - 2 { for k in 0..3 { hs[i][k] = (h[i-2][k] + h[i-1][k] + h[i][k] + h[i+1][k] + h[i+2][k]) / 5.0; } }
        let mut ata = [[0.0f64; 3]; 3];
        let mut atb = [0.0f64; 3];
        let mut rows = Vec::new();
        let mut aa = 0.0;
        let mut cnt = 0.0;
        for i in 4..len - 4 {
            let hd: Vec<f64> = (0..3).map(|k| (hs[i + 1][k] - hs[i - 1][k]) / (2.0 * dt)).collect();
            let hdd: Vec<f64> = (0..3).map(|k| (hs[i + 1][k] - 2.0 * hs[i][k] + hs[i - 1][k]) / (dt * dt)).collect();
            let hh = h[i];
            let w = cross(hh, [hd[0], hd[1], hd[2]]); let w = [-w[0] / (g0 * g0), -w[1] / (g0 * g0), -w[2] / (g0 * g0)];
            let al = cross(hh, [hdd[0], hdd[1], hdd[2]]); let al = [-al[0] / (g0 * g0), -al[1] / (g0 * g0), -al[2] / (g0 * g0)];
            // a = al x r + w x (w x r): column j = al x e_j + w x (w x e_j)
            let mut m = [[0.0; 3]; 3];
            for j in 0..3 {
                let mut e = [0.0; 3]; e[j] = 1.0;
                let c1 = cross(al, e); let c2 = cross(w, cross(w, e));
                for k in 0..3 { m[k][j] = c1[k] + c2[k]; }
            }
            let a: Vec<f64> = (0..3).map(|k| rec[i][k + 1] - hh[k] - tr[i][4 + k]).collect();
            for k in 0..3 { for j in 0..3 { for l in 0..3 { ata[j][l] += m[k][j] * m[k][l]; } atb[j] += m[k][j] * a[k]; } aa += a[k] * a[k]; }
            cnt += 3.0;
            rows.push((m, [a[0], a[1], a[2]], hh));
        }
        // solve 3x3
        let inv = {
            let m = ata;
            let c00 = m[1][1] * m[2][2] - m[1][2] * m[2][1];
            let c01 = m[1][2] * m[2][0] - m[1][0] * m[2][2];
            let c02 = m[1][0] * m[2][1] - m[1][1] * m[2][0];
            let det = m[0][0] * c00 + m[0][1] * c01 + m[0][2] * c02;
            let d = 1.0 / det;
            [[c00 * d, (m[0][2] * m[2][1] - m[0][1] * m[2][2]) * d, (m[0][1] * m[1][2] - m[0][2] * m[1][1]) * d],
             [c01 * d, (m[0][0] * m[2][2] - m[0][2] * m[2][0]) * d, (m[0][2] * m[1][0] - m[0][0] * m[1][2]) * d],
             [c02 * d, (m[0][1] * m[2][0] - m[0][0] * m[2][1]) * d, (m[0][0] * m[1][1] - m[0][1] * m[1][0]) * d]]
        };
        let r: Vec<f64> = (0..3).map(|j| (0..3).map(|l| inv[j][l] * atb[l]).sum()).collect();
        let mut res = 0.0; let mut resh = 0.0; let mut ah = 0.0;
        for (m, a, hh) in &rows {
            let u = [hh[0] / g0, hh[1] / g0, hh[2] / g0];
            let mut e = [0.0; 3];
            for k in 0..3 { e[k] = a[k] - (0..3).map(|j| m[k][j] * r[j]).sum::<f64>(); res += e[k] * e[k]; }
            let ed = e[0]*u[0]+e[1]*u[1]+e[2]*u[2];
            let ad = a[0]*u[0]+a[1]*u[1]+a[2]*u[2];
            resh += e[0]*e[0]+e[1]*e[1]+e[2]*e[2] - ed*ed;
            ah += a[0]*a[0]+a[1]*a[1]+a[2]*a[2] - ad*ad;
        }
        println!("{n:26} r = [{:.3} {:.3} {:.3}] rms a {:.3} resid {:.3}  horiz a {:.3} resid {:.3}", r[0], r[1], r[2], (aa / cnt).sqrt(), (res / cnt).sqrt(), (ah/cnt*1.5).sqrt(), (resh/cnt*1.5).sqrt());
    }
}
