// stock.html's entry point: the printable stock sheet of ?job=ID (see stock.js).

import { initStockPage } from "./stock.js";

initStockPage();
