// Camera mode: this device's camera -> the server over WebRTC (aiortc's server example:
// getUserMedia, offer, wait for ICE gathering, POST /offer, set the answer).

function iceGathered(pc) {
  return new Promise((resolve) => {
    if (pc.iceGatheringState === "complete") return resolve();
    const check = () => {
      if (pc.iceGatheringState === "complete") {
        pc.removeEventListener("icegatheringstatechange", check);
        resolve();
      }
    };
    pc.addEventListener("icegatheringstatechange", check);
  });
}

export async function startCamera(token, onState) {
  if (!navigator.mediaDevices || !navigator.mediaDevices.getUserMedia) {
    throw new Error("this browser offers the camera only on https or localhost: restart "
                    + "with --https and open the https:// URL");
  }
  const stream = await navigator.mediaDevices.getUserMedia({
    video: { width: { ideal: 640 }, height: { ideal: 480 }, facingMode: "environment" },
    audio: false,
  });
  const pc = new RTCPeerConnection();
  for (const track of stream.getVideoTracks()) pc.addTrack(track, stream);
  pc.addEventListener("connectionstatechange", () => onState(pc.connectionState));
  await pc.setLocalDescription(await pc.createOffer());
  await iceGathered(pc);
  const r = await fetch("/offer", {
    method: "POST",
    headers: { "Content-Type": "application/json", "X-Dancingbox-Token": token },
    body: JSON.stringify({ sdp: pc.localDescription.sdp, type: pc.localDescription.type }),
  });
  const answer = await r.json();
  if (!r.ok) {
    for (const t of stream.getTracks()) t.stop();
    pc.close();
    throw new Error(answer.error || `offer refused (HTTP ${r.status})`);
  }
  await pc.setRemoteDescription(answer);
  return { pc, stream };
}
