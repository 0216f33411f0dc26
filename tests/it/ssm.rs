//! Speed and separation monitoring in the product (issue 16, item 4).

use std::path::Path;

use cangate::config::load;
use cangate::harness::lockstep::Lockstep;

fn bench(cfg: &str, seed: u64, faults: &[&str]) -> Lockstep {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(cfg);
    let cfg = load(&path).expect("config");
    Lockstep::new(&cfg, seed, faults).expect("lockstep")
}

#[test]
fn diag() {
    let cfg = std::env::var("SSM_CFG").unwrap_or("config/gateway.toml".into());
    let f = std::env::var("SSM_FAULT").unwrap_or("human:0.4@1+2".into());
    let mut b = bench(&cfg, 1, &[&f]);
    let mut k = 0u64;
    while b.t_ns < 12_000_000_000 {
        if b.step() {
            k += 1;
            let w = std::env::var("SSM_WIN").ok().and_then(|v| v.parse::<f64>().ok()).unwrap_or(-1.0);
            let t = b.t_ns as f64 / 1e9;
            if k % 100 == 0 || (t > w && t < w + 0.06) {
                let s = b.gw().speed_override().sample();
                println!(
                    "{:.3} {:?} s {:.3} tgt {:.3} d {:?} sp {:?} {} vp {:.3} qd {:?}",
                    b.t_ns as f64 / 1e9,
                    b.gw().phase().name(),
                    s.s,
                    s.s_target,
                    s.separation_m,
                    s.s_p_m,
                    b.gw().supervisor().stops().len(),
                    b.gw().speed_override().path_speed(),
                    b.gw().qd()
                );
            }
        }
    }
    println!("{:?}", b.gw().speed_override().report());
    println!("{:?}", b.gw().supervisor().stops());
}
