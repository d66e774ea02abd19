//! Encodes raw RGB24 frames to MP4 through Debian's FFmpeg libraries (ffmpeg-next), with the
//! options `tracekit export --video` passes to PyAV, and prints frames/s and bytes as JSON.
//!
//!     ffmpeg-binding-bench FRAMES.rgb WIDTH HEIGHT ENCODER PIX_FMT OUT.mp4 [key=value ...]
//!
//! FRAMES.rgb holds whole frames back to back (height x width x 3 bytes each); the options are
//! the encoder's (g=2 crf=30 preset=12 ...). Frame i gets pts i in a 1/30 s time base.

use std::time::Instant;

use ff::format::Pixel;
use ffmpeg_next as ff;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 7 {
        return Err("usage: ffmpeg-binding-bench FRAMES.rgb WIDTH HEIGHT ENCODER PIX_FMT OUT.mp4 [key=value ...]".into());
    }
    let raw = std::fs::read(&args[1])?;
    let (w, h): (u32, u32) = (args[2].parse()?, args[3].parse()?);
    let frame_bytes = (w * h * 3) as usize;
    if raw.is_empty() || raw.len() % frame_bytes != 0 {
        return Err(format!("{}: not whole {w}x{h} RGB frames", args[1]).into());
    }
    let pix: Pixel = match args[5].as_str() {
        "yuv420p" => Pixel::YUV420P,
        "yuv444p" => Pixel::YUV444P,
        other => return Err(format!("pixel format {other}: yuv420p or yuv444p").into()),
    };
    ff::init()?;
    let started = Instant::now();
    let codec =
        ff::encoder::find_by_name(&args[4]).ok_or_else(|| format!("no encoder {}", args[4]))?;
    let mut octx = ff::format::output_as(&args[6], "mp4")?;
    let global_header = octx
        .format()
        .flags()
        .contains(ff::format::Flags::GLOBAL_HEADER);
    let mut ost = octx.add_stream(codec)?;
    let mut enc = ff::codec::context::Context::new_with_codec(codec)
        .encoder()
        .video()?;
    enc.set_width(w);
    enc.set_height(h);
    enc.set_format(pix);
    enc.set_time_base((1, 30));
    enc.set_frame_rate(Some((30, 1)));
    if global_header {
        enc.set_flags(ff::codec::Flags::GLOBAL_HEADER);
    }
    let mut opts = ff::Dictionary::new();
    // PyAV's defaults (av/container/output.py, av/codec/context.pyx), which differ from
    // FFmpeg's own (b 200k, one thread): no bit rate target (so libaom's crf is constant
    // quality, not constrained to 200 kb/s), the tolerance PyAV sets, threads chosen by the
    // encoder, slice threading.
    opts.set("b", "0");
    opts.set("bt", "128000");
    opts.set("threads", "auto");
    opts.set("thread_type", "slice");
    for kv in &args[7..] {
        let (k, v) = kv
            .split_once('=')
            .ok_or_else(|| format!("option {kv}: key=value"))?;
        opts.set(k, v);
    }
    let mut encoder = enc.open_with(opts)?;
    ost.set_parameters(&encoder);
    ost.set_time_base((1, 30));
    let mut mux = ff::Dictionary::new();
    mux.set("movflags", "faststart");
    octx.write_header_with(mux)?;
    let ost_tb = octx.stream(0).ok_or("no stream")?.time_base();
    let mut scaler = ff::software::scaling::Context::get(
        Pixel::RGB24,
        w,
        h,
        pix,
        w,
        h,
        ff::software::scaling::Flags::BILINEAR,
    )?;
    let mut src = ff::frame::Video::new(Pixel::RGB24, w, h);
    let mut dst = ff::frame::Video::empty();
    let mut packet = ff::Packet::empty();
    let mut drain = |encoder: &mut ff::encoder::Video,
                     octx: &mut ff::format::context::Output|
     -> Result<(), ff::Error> {
        while encoder.receive_packet(&mut packet).is_ok() {
            packet.set_stream(0);
            packet.rescale_ts((1, 30), ost_tb);
            packet.write_interleaved(octx)?;
        }
        Ok(())
    };
    let frames = raw.len() / frame_bytes;
    for (i, rgb) in raw.chunks_exact(frame_bytes).enumerate() {
        let stride = src.stride(0);
        let row = (w * 3) as usize;
        let data = src.data_mut(0);
        for y in 0..h as usize {
            data[y * stride..y * stride + row].copy_from_slice(&rgb[y * row..(y + 1) * row]);
        }
        scaler.run(&src, &mut dst)?;
        dst.set_pts(Some(i as i64));
        encoder.send_frame(&dst)?;
        drain(&mut encoder, &mut octx)?;
    }
    encoder.send_eof()?;
    drain(&mut encoder, &mut octx)?;
    octx.write_trailer()?;
    let secs = started.elapsed().as_secs_f64();
    let bytes = std::fs::metadata(&args[6])?.len();
    println!(
        "{{\"encoder\": \"{}\", \"pix_fmt\": \"{}\", \"frames\": {frames}, \"seconds\": {secs:.3}, \"frames_per_s\": {:.1}, \"bytes\": {bytes}}}",
        args[4],
        args[5],
        frames as f64 / secs
    );
    Ok(())
}
