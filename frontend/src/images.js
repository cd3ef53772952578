// Images the pages send to the server: drawn on white paper, so that transparency reads as
// paper (a photo of a drawing for tracing, a study's reference image).

// `source` (an Image or ImageBitmap of width x height pixels) at `scale` times its size on a
// white canvas of at least one pixel a side.
export function onWhite(source, width, height, scale) {
  const canvas = document.createElement("canvas");
  canvas.width = Math.max(1, Math.round(width * scale));
  canvas.height = Math.max(1, Math.round(height * scale));
  const g = canvas.getContext("2d");
  g.fillStyle = "#fff";
  g.fillRect(0, 0, canvas.width, canvas.height);
  g.drawImage(source, 0, 0, canvas.width, canvas.height);
  return canvas;
}
