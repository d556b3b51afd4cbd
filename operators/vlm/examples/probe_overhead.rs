//! Times the stages of one ranking call with camera-size images (mock answers at once).
use std::time::Instant;
use dataflow_api::messages::vlm::ImageRole;
use dataflow_api::message::Encode;
use dataflow_vlm::backend::openai::{OpenAiClient, OpenAiConfig};
use dataflow_vlm::backend::VlmBackend;
use dataflow_vlm::bench::{candidates, example_task};
use dataflow_vlm::decision::{self, StepContext};
use dataflow_vlm::mock::{MockServer, textured_png, valid_answers};

fn main() {
    let png = textured_png(1280, 720, 90, 8);
    let server = MockServer::start(valid_answers(std::time::Duration::ZERO)).unwrap();
    let c = OpenAiClient::new(OpenAiConfig { base_url: server.base_url(), api_key_env: None, ..Default::default() }).unwrap();
    let t = example_task();
    let sc = StepContext { task: t.task, trial: 0, step: 0, object: "d".into(), sub_instruction: "x".into() };
    for _ in 0..3 {
        let t0 = Instant::now();
        let imgs = [(ImageRole::AffordanceRgb, png.as_slice()), (ImageRole::ObstacleMapPlus, png.as_slice())];
        let q = decision::ranking_query(&sc, 1, 3, &candidates(1), &imgs, &Default::default()).unwrap();
        let t1 = Instant::now();
        let a = c.ask(&q, None).unwrap();
        let t2 = Instant::now();
        let bytes = q.encode_body().unwrap().to_vec();
        let t3 = Instant::now();
        let m = c.query_messages(&q);
        let t4 = Instant::now();
        println!("request messages {:.1} ms ({} parts)", (t4 - t3).as_secs_f64() * 1e3, m.len());
        println!("build {:.1} ms, ask {:.1} ms, encode query {:.1} ms ({} bytes), {:?}", (t1 - t0).as_secs_f64() * 1e3, (t2 - t1).as_secs_f64() * 1e3, (t3 - t2).as_secs_f64() * 1e3, bytes.len(), a.indices);
    }
}
